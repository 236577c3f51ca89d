"""The page's own connection watchdog (D13): when the server stops answering, a banner
across the top of the page says so plainly, instead of viser's small red "…".

A dead server cannot push anything, so this runs in the browser. viser 1.1.1 has no hook
for page scripts; its HTML element is inserted with ``innerHTML``, where a ``<script>`` does
not run but an image's ``onerror`` does: that starts the watchdog once per page. It asks
the server for a small path every :data:`POLL_MS` (any HTTP answer, a 404 too, means it is
alive) and shows the banner after :data:`MISSES_BEFORE_BANNER` failed polls in a row.
"""

from __future__ import annotations

POLL_MS = 1500
"""Milliseconds between the watchdog's polls."""
POLL_TIMEOUT_MS = 4000
"""A poll that takes longer than this, milliseconds, counts as failed."""
MISSES_BEFORE_BANNER = 2
"""Failed polls in a row before the banner shows (one slow answer under load is not a death)."""
BANNER_ID = "cmd-planner-offline"
"""The banner's DOM id (the browser tests look for it)."""
BANNER_TITLE = "No connection to the planner server"
"""The banner's first words."""

_JS = f"""
if (window.__cmdPlannerWatchdog) return;
window.__cmdPlannerWatchdog = true;
var misses = 0, since = null;
var alive = new URL("cmd-planner-alive", window.location.href).href;
function banner() {{
  var b = document.getElementById("{BANNER_ID}");
  if (b) return b;
  b = document.createElement("div");
  b.id = "{BANNER_ID}";
  b.setAttribute("role", "alert");
  b.style.cssText = "position:fixed;top:0;left:0;right:0;z-index:2147483647;display:none;" +
    "padding:14px 20px;background:#b71c1c;color:#fff;font:600 16px/1.4 sans-serif;" +
    "box-shadow:0 2px 8px rgba(0,0,0,.4);text-align:center";
  document.body.appendChild(b);
  return b;
}}
function show(on) {{
  var b = banner();
  if (on) {{
    b.textContent = "\\u26a0 {BANNER_TITLE} (since " + since.toLocaleTimeString() + "). " +
      "It has stopped or the network is down: nothing done on this page now reaches it. " +
      "The page reconnects by itself when the server is back; the server restores its autosave.";
  }}
  b.style.display = on ? "block" : "none";
}}
function poll() {{
  var ctl = new AbortController();
  var timer = setTimeout(function () {{ ctl.abort(); }}, {POLL_TIMEOUT_MS});
  fetch(alive + "?t=" + Date.now(), {{cache: "no-store", signal: ctl.signal}}).then(function () {{
    clearTimeout(timer); misses = 0; since = null; show(false);
  }}, function () {{
    clearTimeout(timer); misses += 1;
    if (since === null) since = new Date();
    if (misses >= {MISSES_BEFORE_BANNER}) show(true);
  }}).finally(function () {{ setTimeout(poll, {POLL_MS}); }});
}}
poll();
"""


def watchdog_html() -> str:
    """The HTML element that starts the watchdog (it shows nothing itself)."""
    return (
        f'<script type="text/plain" id="cmd-planner-watchdog-js">{_JS}</script>'
        '<img alt="" src="data:," style="display:none" onerror="if(!window.__cmdPlannerWatchdog)'
        "{new Function(document.getElementById('cmd-planner-watchdog-js').textContent)()}\">"
    )
