"""Mouse gestures on the Annotate tab's two views: the wheel zooms about the pointer, a
drag pans.

Page JS turns a gesture into a small JSON command in a hidden textbox; ``apply_gesture``
applies it to the session. One command is in flight at a time (``DONE_JS`` runs when its
redraw is in); gestures made meanwhile add up into the next one. A drag moves the image
with the pointer while it lasts, and the click the browser fires after it never reaches
the view, so it places no landmark.
"""

from __future__ import annotations

import json

from annotate.session import AnnotateSession

COMMAND_ID = "view_gesture"  # elem_id of the hidden textbox the commands go through
WHEEL_FACTOR = 1.25  # zoom per wheel notch
NOTCH = 100  # a mouse wheel notch, in the wheel event's pixels (deltaMode 0)
DRAG_PIXELS = 4  # screen pixels a press must move to pan rather than click
GESTURES_HELP = "Mouse: the wheel over a view zooms about the pointer; drag to pan."


def apply_gesture(session: AnnotateSession, command: str) -> str:
    """Apply ``{"which": 0|1, "kind": "zoom", "steps", "fx", "fy"}`` (wheel notches,
    positive in, at fraction (fx, fy) of the view) or ``{"which", "kind": "pan", "dx",
    "dy"}`` (the drag in fractions of the view); returns the status message."""
    gesture = json.loads(command)
    which = int(gesture["which"])
    if which not in (0, 1):
        raise ValueError(f"no view {which}")
    if gesture["kind"] == "zoom":
        factor = WHEEL_FACTOR ** float(gesture["steps"])
        return session.zoom_at(which, factor, float(gesture["fx"]), float(gesture["fy"]))
    return session.pan(which, float(gesture["dx"]), float(gesture["dy"]))


INSTALL_JS = (
    """() => {
  if (window.annotateGestures) return [];
  const NOTCH = """
    + str(NOTCH)
    + ", DRAG = "
    + str(DRAG_PIXELS)
    + ", BOX = '#"
    + COMMAND_ID
    + """ textarea';
  const queue = [], shown = [null, null];
  let busy = false, sent = 0, drag = null, swallow = false;
  const view = (target) => target.closest?.('#view0, #view1');
  const index = (element) => (element.id === 'view0' ? 0 : 1);
  // where the image is drawn in its box (as Gradio maps clicks), or was while it reloads
  const drawn = (element) => {
    const img = element.querySelector('img'), box = img?.getBoundingClientRect();
    const i = index(element);
    if (!img) shown[i] = null;
    else if (img.naturalWidth && box.width) {
      const r = Math.min(box.width / img.naturalWidth, box.height / img.naturalHeight, 1);
      const w = img.naturalWidth * r, h = img.naturalHeight * r;
      shown[i] = {left: box.left + (box.width - w) / 2, top: box.top + (box.height - h) / 2, w, h};
    }
    return shown[i];
  };
  const send = () => {
    const box = document.querySelector(BOX);
    if (busy || !queue.length || !box) return;
    busy = true;
    box.value = JSON.stringify({...queue.shift(), sent: ++sent});
    box.dispatchEvent(new Event('input', {bubbles: true}));
  };
  const push = (command) => {
    const last = queue[queue.length - 1];
    if (last?.which !== command.which || last.kind !== command.kind) queue.push(command);
    else if (command.kind === 'zoom') {
      Object.assign(last, {steps: last.steps + command.steps, fx: command.fx, fy: command.fy});
    } else Object.assign(last, {dx: last.dx + command.dx, dy: last.dy + command.dy});
    send();
  };
  document.addEventListener('wheel', (event) => {
    const element = view(event.target), d = element && drawn(element);
    if (!d) return;
    event.preventDefault();  // the page does not scroll under a view
    const clip = (f) => Math.min(1, Math.max(0, f));
    const notches = {0: 1 / NOTCH, 1: 1 / 3, 2: 1}[event.deltaMode];  // pixels, lines, pages
    push({which: index(element), kind: 'zoom', steps: -event.deltaY * notches,
          fx: clip((event.clientX - d.left) / d.w), fy: clip((event.clientY - d.top) / d.h)});
  }, {passive: false});
  document.addEventListener('dragstart', (event) => {
    if (view(event.target)) event.preventDefault();
  });
  document.addEventListener('pointerdown', (event) => {
    swallow = false;
    const element = view(event.target), img = event.target.closest?.('img');
    if (event.button !== 0 || !element || !img?.naturalWidth) return;
    drag = {element, img, d: drawn(element), x: event.clientX, y: event.clientY, moved: false};
  });
  window.addEventListener('pointermove', (event) => {
    if (!drag) return;
    const dx = event.clientX - drag.x, dy = event.clientY - drag.y;
    if (!drag.moved && Math.hypot(dx, dy) < DRAG) return;
    drag.moved = true;
    Object.assign(drag.img.style, {transform: `translate(${dx}px, ${dy}px)`, cursor: 'grabbing'});
  });
  window.addEventListener('pointerup', (event) => {
    const done = drag;
    drag = null;
    if (!done?.moved) return;
    swallow = true;  // the click that follows is the drag's, not a landmark
    done.img.style.cursor = '';
    push({which: index(done.element), kind: 'pan',
          dx: (event.clientX - done.x) / done.d.w, dy: (event.clientY - done.y) / done.d.h});
  });
  window.addEventListener('pointercancel', () => {
    if (drag) Object.assign(drag.img.style, {transform: '', cursor: ''});
    drag = null;
  });
  window.addEventListener('click', (event) => {
    if (!swallow) return;
    swallow = false;
    if (!view(event.target)) return;
    event.stopPropagation();
    event.preventDefault();
  }, true);
  window.annotateGestures = {
    done() {  // the command's redraw is in: drop the drag's shift once the new image shows
      busy = false;
      requestAnimationFrame(() => {
        for (const img of document.querySelectorAll('#view0 img, #view1 img')) {
          if (drag?.img !== img) img.decode().catch(() => {}).then(() => img.style.transform = '');
        }
      });
      send();
    },
  };
  return [];
}"""
)

DONE_JS = "() => { window.annotateGestures?.done(); return []; }"
