"""The participant page's own chrome: what of viser's page a participant sees and can do.

viser 1.1.1 lets a server hide its logo and share button (``configure_theme``) but not its
other controls: the sliders icon (websocket URL, Save Canvas, Reset View, Dev Settings, the
scene tree with eye toggles), the dock strip with the "»" collapse button and the panel's
grip and resize edges, or the bottom sheet's collapse on phones. So the participant page
carries a style sheet and a small page script of its own, sent once per client
(:func:`install`) and active only while the page shows the participant's marker
(:func:`marker_html`, one hidden GUI element of :class:`~station.ui.participant.ParticipantScreen`).
When the page becomes the operator's (the login removes the marker) every rule and guard
is off again: the operator gets viser's page back as it is, zoom included.

On the participant page:

- viser's controls are ``display: none`` (neither visible nor focusable) and the panel
  cannot be dragged, resized or collapsed;
- phones (viewport at most 36 em wide, viser's bottom-sheet layout): the panel is a fixed
  band below the task canvas instead of a sheet over it (:data:`PHONE_PANEL_SHARE` of the
  height on the task screen, all of it on the form screens), so no task item is ever
  under the panel; below :data:`MIN_SIZE_PX` (or a phone held sideways) the page says so
  instead of showing the task;
- page zoom is off (viewport ``user-scalable=no``, ``touch-action``, Safari's gesture
  events), a second finger ends a touch drag where it is and moves nothing until every
  finger is lifted, and viser's camera keys do nothing;
- text is 16 px, every button at least 44 px high on touch screens (36 px with a mouse);
- each NASA-TLX scale (:mod:`station.ui.tlx_form`) is one radio group: one row of 21
  buttons in value order, or one column when the panel is narrower than
  :data:`TLX_ROW_MIN_PX`; one Tab stop per scale, arrow keys / Home / End move and choose;
  the value the station received is filled (``aria-checked``), its label unchanged.
"""

from __future__ import annotations

import html
import json

import viser
from viser import _messages

PHONE_MAX_WIDTH_EM = 36
"""viser's phone layout (Mantine's ``xs`` breakpoint): at most this wide, the panel is a
bottom sheet; wider, it is docked beside the canvas."""
PHONE_PANEL_SHARE = 0.42
"""Share of a phone's height the panel takes on the task screen (the canvas the rest)."""
MIN_SIZE_PX = (360, 440)
"""Smallest supported viewport (CSS px, width x height): smaller (a phone held sideways is
under 440 px high) shows :data:`TOO_SMALL_TEXT` instead of the task."""
TLX_ROW_MIN_PX = 580
"""A TLX scale is one row of 21 buttons from this panel width on (>= 26 px per button,
labels 14 px), one column (16 px labels) below it."""
TOO_SMALL_TEXT = ("This screen is too small for the task. Please turn your device upright "
                  "or use a larger screen (at least 360 \u00d7 440 px); if you cannot, "
                  "tell the experimenter.")

_P = 'html[data-station-page="participant"]'
_PHONE = f"@media (max-width: {PHONE_MAX_WIDTH_EM}em)"
_TOO_SMALL = (f"@media (max-width: {MIN_SIZE_PX[0] - 0.02}px), (max-height: "
              f"{MIN_SIZE_PX[1] - 0.02}px)")

CSS = f"""
{_P}, {_P} body {{ touch-action: pan-x pan-y; overscroll-behavior: none; }}
{_P} canvas, {_P} [data-station-canvasbox] {{ touch-action: none; }}
/* viser's own controls: not shown, not focusable, not draggable */
{_P} [data-dock-region-handle], {_P} [data-dock-region-resize], {_P} [data-dock-resize],
{_P} [data-dock-region-collapse], {_P} [data-dock-divider], {_P} [data-dock-minimize],
{_P} [data-dock-minimize-all],
{_P} button:has(.tabler-icon-adjustments), {_P} button:has(.tabler-icon-arrow-back),
{_P} button:has(.tabler-icon-share), {_P} button:has(.tabler-icon-list-search)
  {{ display: none !important; }}
{_P} [data-dock-header], {_P} [data-station-sheet-handle] {{ pointer-events: none; }}
/* text and targets */
{_P} [data-station-panel] {{ font-size: 16px; line-height: 1.45; }}
{_P} [data-station-panel] p, {_P} [data-station-panel] li,
{_P} [data-station-panel] label, {_P} [data-station-panel] button,
{_P} [data-station-panel] input {{ font-size: 16px !important; }}
{_P} [data-station-panel] h1 {{ font-size: 28px; }}
{_P} [data-station-panel] h2 {{ font-size: 24px; }}
{_P} [data-station-panel] h3 {{ font-size: 20px; }}
{_P} [data-station-panel] button {{ min-height: 36px; min-width: 24px; }}
{_P} [data-station-folder] {{ min-height: 28px; display: flex; align-items: center; font-size: 16px;
  gap: 0.3em; cursor: pointer; }}
@media (pointer: coarse) {{
  {_P} [data-station-panel] button {{ min-height: 44px; }}
}}
/* NASA-TLX: one scale = one row (or one column) of equal buttons in value order */
{_P} [data-station-tlx-row] {{ container-type: inline-size; display: block !important; }}
{_P} [data-station-tlx-row] > :first-child {{ display: none !important; }}
{_P} .station-scale-head {{ padding: 0.6em 10px 0.2em; }}
{_P} .station-scale-head p {{ margin: 0; }}
{_P} [data-station-tlx-buttons] {{ flex-wrap: nowrap !important; gap: 1px !important; }}
{_P} [data-station-tlx-buttons] > button {{ flex: 1 1 0 !important; min-width: 24px !important;
  padding: 0 !important; font-size: 14px !important; }}
{_P} [data-station-tlx-buttons] > button[aria-checked="true"] {{
  background: var(--mantine-primary-color-filled) !important; color: #fff !important;
  border-color: var(--mantine-primary-color-filled) !important; }}
{_P} [data-station-tlx-buttons] > button:focus-visible {{
  outline: 3px solid #fff; outline-offset: 1px; }}
@container (max-width: {TLX_ROW_MIN_PX - 0.02}px) {{
  {_P} [data-station-tlx-buttons] {{ flex-direction: column !important; align-items: stretch;
    gap: 3px !important; }}
  {_P} [data-station-tlx-buttons] > button {{ flex: 0 0 auto !important; width: 100%;
    font-size: 16px !important; }}
}}
.station-too-small {{ display: none; }}
/* phones: the panel is a band below the canvas, never a sheet over it */
{_PHONE} {{
  {_P} [data-station-row] {{ flex-direction: column !important; }}
  {_P} [data-station-canvasbox] {{ flex: 1 1 0 !important; height: auto !important;
    min-height: 0 !important; }}
  {_P} [data-station-sheet] {{ position: relative !important; width: 100% !important;
    max-height: none !important; flex: 0 0 {PHONE_PANEL_SHARE * 100:.0f}% !important;
    height: {PHONE_PANEL_SHARE * 100:.0f}% !important; transition: none !important; }}
  {_P}:not([data-station-screen="task"]) [data-station-sheet] {{
    flex: 1 1 100% !important; height: 100% !important; }}
  {_P}:not([data-station-screen="task"]) [data-station-canvasbox] {{
    flex: 0 0 0 !important; }}
  {_P} [data-station-sheet] [data-station-sheet-inner] {{ width: 100% !important; }}
}}
{_TOO_SMALL} {{
  {_P} .station-too-small {{ display: flex; position: fixed; inset: 0; z-index: 100000;
    align-items: center; justify-content: center; padding: 24px; text-align: center;
    background: #1a1b1e; color: #fff; font-size: 20px; line-height: 1.5; }}
}}
"""

JS = """
(() => {
  if (window.__stationPage) { window.__stationPage.refresh(); return; }
  const root = document.documentElement;
  const page = window.__stationPage = {};
  const style = document.createElement('style');
  style.id = 'station-page-style';
  style.textContent = %(css)s;
  document.head.appendChild(style);
  let meta = document.querySelector('meta[name=viewport]');
  if (!meta) { meta = document.createElement('meta'); meta.name = 'viewport';
    meta.content = 'width=device-width, initial-scale=1'; document.head.appendChild(meta); }
  const viserMeta = meta.content;
  const noZoom = 'width=device-width, initial-scale=1, maximum-scale=1, user-scalable=no';
  const tooSmall = document.createElement('div');
  tooSmall.className = 'station-too-small';
  tooSmall.setAttribute('role', 'alert');
  tooSmall.textContent = %(too_small)s;
  document.body.appendChild(tooSmall);
  const participant = () => root.dataset.stationPage === 'participant';
  let seen = false;
  const setAttr = (el, name, value) => { if (el.getAttribute(name) !== value) el.setAttribute(name, value); };

  // the elements the style sheet needs names for (React keeps attributes it did not set)
  const tagLayout = () => {
    const canvas = document.querySelector('canvas[data-engine]');
    const dockRoot = canvas && canvas.closest('[data-dock-root]');
    const box = dockRoot && dockRoot.parentElement && dockRoot.parentElement.parentElement;
    const row = box && box.parentElement;
    if (box) setAttr(box, 'data-station-canvasbox', '');
    if (row) {
      setAttr(row, 'data-station-row', '');
      const sheet = [...row.children].find((c) => c.classList.contains('mantine-Paper-root'));
      if (sheet) {
        setAttr(sheet, 'data-station-sheet', '');
        const handle = sheet.querySelector('.tabler-icon-cloud-check, .tabler-icon-player-pause');
        const bar = handle && handle.closest('[style*="cursor: pointer"]');
        if (bar) setAttr(bar, 'data-station-sheet-handle', '');
        const inner = sheet.querySelector('.mantine-ScrollArea-content > div');
        if (inner) setAttr(inner, 'data-station-sheet-inner', '');
      }
    }
    const marker = document.querySelector('[data-station-participant]');
    const panel = marker && (marker.closest('[data-dock-leaf]') || marker.closest('.mantine-Paper-root'));
    if (panel) {
      setAttr(panel, 'data-station-panel', '');
      // a folder's title (the operator's login) opens on a click only: make it a button
      for (const title of panel.querySelectorAll('.mantine-Paper-root > .mantine-Paper-root:first-child')) {
        setAttr(title, 'role', 'button');
        setAttr(title, 'tabindex', '0');
        setAttr(title, 'data-station-folder', '');
      }
    }
  };

  // each TLX scale: a radio group with one Tab stop; the received value is checked
  const tagScales = () => {
    for (const head of document.querySelectorAll('[data-station-scale]')) {
      const label = document.querySelector('label[for="' + CSS.escape(head.dataset.stationScale) + '"]');
      const row = label && label.closest('.mantine-Flex-root');
      const buttons = row ? [...row.querySelectorAll('button')] : [];
      if (!buttons.length) continue;
      setAttr(row, 'data-station-tlx-row', '');
      const group = buttons[0].parentElement;
      setAttr(group, 'data-station-tlx-buttons', '');
      setAttr(group, 'role', 'radiogroup');
      setAttr(group, 'aria-labelledby', head.id);
      const value = head.dataset.stationValue || '';
      const checked = buttons.findIndex((b) => b.textContent.trim() === value);
      const focused = buttons.indexOf(document.activeElement);
      const stop = focused >= 0 ? focused : (checked >= 0 ? checked : 0);
      buttons.forEach((b, i) => {
        setAttr(b, 'role', 'radio');
        setAttr(b, 'aria-checked', String(i === checked));
        setAttr(b, 'tabindex', i === stop ? '0' : '-1');
      });
    }
  };

  const refresh = page.refresh = () => {
    const marker = document.querySelector('[data-station-participant]');
    if (marker) seen = true;
    if (marker || !seen) {
      setAttr(root, 'data-station-page', 'participant');
      setAttr(root, 'data-station-screen', marker ? marker.dataset.stationScreen : '');
      if (meta.content !== noZoom) meta.content = noZoom;
    } else {
      root.removeAttribute('data-station-page');
      root.removeAttribute('data-station-screen');
      if (meta.content !== viserMeta) meta.content = viserMeta;
    }
    tagLayout();
    tagScales();
  };
  let queued = false;
  new MutationObserver(() => {
    if (queued) return;
    queued = true;
    requestAnimationFrame(() => { queued = false; refresh(); });
  }).observe(document.body, {childList: true, subtree: true, characterData: true});
  refresh();

  // keys: arrows within a TLX scale; viser's camera keys do nothing on this page
  const cameraKeys = new Set(['KeyW', 'KeyA', 'KeyS', 'KeyD', 'KeyQ', 'KeyE', 'ArrowUp',
                              'ArrowDown', 'ArrowLeft', 'ArrowRight', 'PageUp', 'PageDown']);
  window.addEventListener('keydown', (e) => {
    if (!participant()) return;
    const t = e.target;
    const group = t && t.getAttribute && t.getAttribute('role') === 'radio' && t.parentElement;
    if (group && group.getAttribute('role') === 'radiogroup') {
      const buttons = [...group.querySelectorAll(':scope > button')];
      const i = buttons.indexOf(t);
      const step = {ArrowRight: 1, ArrowDown: 1, ArrowLeft: -1, ArrowUp: -1}[e.key];
      let next = null;
      if (step) next = buttons[(i + step + buttons.length) %% buttons.length];
      else if (e.key === 'Home') next = buttons[0];
      else if (e.key === 'End') next = buttons[buttons.length - 1];
      if (next) {
        e.preventDefault(); e.stopImmediatePropagation();
        buttons.forEach((b) => setAttr(b, 'tabindex', b === next ? '0' : '-1'));
        next.focus();
        if (!next.disabled) next.click();
        return;
      }
    }
    if (t && t.hasAttribute && t.hasAttribute('data-station-folder') &&
        (e.key === 'Enter' || e.key === ' ')) {
      e.preventDefault(); t.click(); return;
    }
    const form = t && t.closest && t.closest('input, textarea, select, [contenteditable]');
    if (cameraKeys.has(e.code) && !form) e.stopImmediatePropagation();
  }, true);

  // touch: one finger drags; a second finger ends the drag where it is and nothing moves
  // until every finger is lifted. Pinch and double-tap never zoom the page.
  const touches = new Map();
  let blocked = false;
  let synthetic = false;
  const guard = (e) => {
    if (synthetic) return;
    if (e.type === 'pointerdown' && participant() && e.target.closest &&
        e.target.closest('[data-station-canvasbox]')) {
      // viser calls preventDefault on a drag's pointerdown inside react-three-fiber's
      // passive listener, which Chromium ignores with "Unable to preventDefault inside
      // passive event listener": make that call the no-op it is anyway (the canvas's
      // touch-action: none already keeps the browser's touch gestures off it)
      Object.defineProperty(e, 'preventDefault', {value: () => {}});
    }
    if (e.pointerType !== 'touch') return;
    if (e.type === 'pointerdown') {
      touches.set(e.pointerId, [e.clientX, e.clientY]);
      if (touches.size > 1 && participant() && !blocked) {
        blocked = true;
        for (const [id, xy] of touches) {
          if (id === e.pointerId) continue;
          synthetic = true;
          try {
            window.dispatchEvent(new PointerEvent('pointercancel', {pointerId: id,
              pointerType: 'touch', clientX: xy[0], clientY: xy[1], bubbles: true}));
          } finally { synthetic = false; }
        }
      }
    } else if (e.type === 'pointermove' && touches.has(e.pointerId)) {
      touches.set(e.pointerId, [e.clientX, e.clientY]);
    }
    const stop = blocked;
    if (e.type === 'pointerup' || e.type === 'pointercancel') {
      touches.delete(e.pointerId);
      if (touches.size === 0) blocked = false;
    }
    if (stop) e.stopImmediatePropagation();
  };
  for (const type of ['pointerdown', 'pointermove', 'pointerup', 'pointercancel'])
    window.addEventListener(type, guard, true);
  window.addEventListener('touchmove', (e) => {
    if (participant() && e.touches.length > 1 && e.cancelable) e.preventDefault();
  }, {passive: false, capture: true});
  for (const type of ['gesturestart', 'gesturechange'])
    window.addEventListener(type, (e) => { if (participant()) e.preventDefault(); },
                            {passive: false});
})();
"""


def page_script() -> str:
    """The page script with its style sheet (runs once per page; a rerun only refreshes)."""
    return JS % {"css": json.dumps(CSS), "too_small": json.dumps(TOO_SMALL_TEXT)}


def install(client: viser.ClientHandle) -> None:
    """Send the participant page's style sheet and script to ``client`` (once per client)."""
    client.gui._websock_interface.queue_message(  # noqa: SLF001 - viser has no public API
        _messages.RunJavascriptMessage(source=page_script()))


def marker_html(screen: str) -> str:
    """The hidden element that makes a page the participant's, naming the screen shown."""
    return (f'<div data-station-participant data-station-screen="{html.escape(screen)}" '
            'hidden></div>')
