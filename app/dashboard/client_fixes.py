"""Three fixes of the viser 1.1 browser client, sent to every browser as page scripts.

viser runs ``RunJavascriptMessage`` sources in each browser (it loads plotly.js that way)
and replays them to browsers that join later, so these run everywhere the dashboard is
open. Each is a guard around one observed fault, not a change of behaviour:

- **Arrow keys on a focused control moved the camera.** viser's keyboard camera
  (WASD/QE and the arrow keys) listens on ``document`` and ignores only text inputs, so a
  focused slider thumb (a ``div`` with ``role="slider"``), tab or dropdown both changed
  its value and orbited the view. The guard stops those key events at ``document.body``
  after the control (React listens on its root, inside ``body``) has handled them, so
  the camera listener never sees them; on the 3-D canvas the keys still move the camera.
- **plotly's "_redrawFromAutoMarginCount" console error (twice per page load).** viser
  draws each plot with ``Plotly.react`` as soon as it mounts, then ``dock_right()``
  re-mounts the panel about a second later and ``Plotly.purge`` empties the plot's
  ``div`` while plotly's first, asynchronous draw is still running; when that draw ends
  it reads ``gd._fullLayout._redrawFromAutoMarginCount`` of a purged ``div``. The guard
  defers a purge until the pending draw of that ``div`` has settled.
- **A number box left empty.** Typing "abc" into a number box: the box drops the letters
  and stays empty, nothing reaches the server, and the box no longer shows the value the
  results are for. When such a box loses focus (or Enter is pressed) with no number in
  it, the guard puts back the value it had and says so beside it for a few seconds.
  (Numbers that reach the server and are refused are put back by the dashboard.)
"""

from __future__ import annotations

import viser

from app.dashboard import page_js, plotly_loader

KEY_GUARD_JS = """
(() => {
  if (window.__augurKeyGuard) return;
  window.__augurKeyGuard = true;
  const cameraKeys = new Set(["KeyW", "KeyA", "KeyS", "KeyD", "KeyQ", "KeyE",
    "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight"]);
  const control = '[role="slider"], [role="tab"], [role="combobox"], [role="listbox"], ' +
    '[role="option"], [role="switch"], [role="checkbox"], button, select, input, textarea';
  const guard = (event) => {
    const target = event.target;
    if (!cameraKeys.has(event.code) || !(target instanceof Element)) return;
    if (target.closest("canvas")) return;
    if (target.closest(control)) event.stopPropagation();
  };
  document.body.addEventListener("keydown", guard);
  document.body.addEventListener("keyup", guard);
})();
"""

PLOTLY_PURGE_GUARD_JS = """
(() => {
  const install = (P) => {
    if (!P || P.__augurPurgeGuard) return;
    P.__augurPurgeGuard = true;
    const react = P.react, purge = P.purge;
    P.react = function (gd, ...rest) {
      const drawn = react.call(this, gd, ...rest);
      gd.__augurPending = Promise.resolve(drawn).catch(() => undefined);
      return drawn;
    };
    P.purge = function (gd) {
      const pending = gd && gd.__augurPending;
      if (pending) {
        gd.__augurPending = undefined;
        pending.then(() => purge.call(P, gd));
        return gd;
      }
      return purge.call(this, gd);
    };
  };
  // plotly.js itself, not the stand-in the page has until it runs (plotly_loader),
  // which says when it has, before it draws a plot.
  if (window.Plotly && !window.Plotly.__augurShim) { install(window.Plotly); return; }
  window.addEventListener("READY_EVENT", () => install(window.Plotly), { once: true });
})();
""".replace("READY_EVENT", plotly_loader.READY_EVENT)


NUMBER_BOX_GUARD_JS = r"""
(() => {
  if (window.__augurNumberGuard) return;
  window.__augurNumberGuard = true;
  const isBox = (t) => t instanceof HTMLInputElement &&
    t.classList.contains("mantine-NumberInput-input");
  const number = /^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/;
  const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  const restore = (box) => {
    const text = box.value.trim();
    if (number.test(text) || box.__augurLast === undefined) return;
    const last = box.__augurLast;
    setValue.call(box, last);
    box.dispatchEvent(new Event("input", { bubbles: true }));
    const note = document.createElement("div");
    note.className = "augur-refused";
    note.textContent = (text === "" ? "not a number" : `"${text}" is not a number`) +
      `: back to ${last}`;
    note.style.cssText = "position:fixed;z-index:10000;background:#fff3f3;color:#b00;" +
      "border:1px solid #e99;border-radius:4px;padding:2px 6px;font-size:12px;";
    const r = box.getBoundingClientRect();
    note.style.left = `${Math.max(4, r.right - 220)}px`;
    note.style.top = `${r.bottom + 2}px`;
    document.body.appendChild(note);
    setTimeout(() => note.remove(), 4000);
  };
  document.addEventListener("focusin", (e) => {
    const box = e.target;
    if (isBox(box) && number.test(box.value.trim())) box.__augurLast = box.value;
  }, true);
  document.addEventListener("focusout", (e) => { if (isBox(e.target)) restore(e.target); }, true);
  document.addEventListener("keydown", (e) => {
    if (e.key === "Enter" && isBox(e.target)) restore(e.target);
  }, true);
})();
"""


def install(server: viser.ViserServer) -> None:
    """Send the guards to every browser (now and later)."""
    for source in (KEY_GUARD_JS, PLOTLY_PURGE_GUARD_JS, NUMBER_BOX_GUARD_JS):
        page_js.run(server.gui, source)
