"""Keyboard shortcuts of the Annotate tab: a key presses one of its buttons.

Installed once per page when the tab is first shown; keys do nothing while the tab is
hidden or while the focus is in a text field.
"""

from __future__ import annotations

# key (as KeyboardEvent.key, with "ctrl+" for Ctrl or Cmd) -> (button elem_id, what it does)
SHORTCUTS = {
    "a": ("accept_prediction", "accept the predicted partner"),
    "Delete": ("delete", "delete the selected landmark (Backspace too)"),
    "Backspace": ("delete", None),
    "Escape": ("cancel", "cancel the pending point or selection"),
    "ctrl+z": ("undo", "undo"),
    "ctrl+y": ("redo", "redo (Ctrl+Shift+Z too)"),
    "ctrl+Z": ("redo", None),
    "s": ("accept_suggestion", "accept suggestion S1"),
    "r": ("reject_suggestion", "reject suggestion S1"),
    "n": ("next_pair", "next pair of the project"),
}


def shortcuts_markdown() -> str:
    """The shortcuts as the tab lists them."""
    names = {"ctrl+z": "Ctrl+Z", "ctrl+y": "Ctrl+Y", "Delete": "Delete", "Escape": "Esc"}
    parts = [
        f"**{names.get(key, key.upper())}** {what}"
        for key, (_, what) in SHORTCUTS.items()
        if what is not None
    ]
    return "Keys (outside text fields): " + " · ".join(parts) + "."


INSTALL_JS = (
    """() => {
  if (window.annotateShortcuts) return [];
  window.annotateShortcuts = true;
  const buttons = """
    + repr({key: target for key, (target, _) in SHORTCUTS.items()}).replace("'", '"')
    + """;
  document.addEventListener('keydown', (event) => {
    if (event.target.closest?.('input, textarea, select, [contenteditable=true]')) return;
    const tab = [...document.querySelectorAll('button[role=tab]')]
      .find((b) => b.innerText.trim() === 'Annotate');
    if (tab?.getAttribute('aria-selected') !== 'true') return;
    const key = (event.ctrlKey || event.metaKey ? 'ctrl+' : '') + event.key;
    const button = document.getElementById(buttons[key]);
    if (!button || button.disabled) return;
    event.preventDefault();
    button.click();
  });
  return [];
}"""
)
