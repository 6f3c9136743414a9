"""What the command line and the dashboard both run: recordings, fine positioning, plans.

No viser and no argparse here: a workflow takes validated values and callbacks for
progress and returns a result.
"""
