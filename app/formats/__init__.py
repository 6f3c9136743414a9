"""Files and documents in and out: the analysis request in user units, tracker data,
recordings, transforms, result JSON/CSV, figures and report contents."""
