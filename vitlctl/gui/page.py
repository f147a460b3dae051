"""The page viser serves, with one addition of ours: every input's label names its input.

viser 1.1's client draws a labelled input as ``<label for=UUID>`` beside the
input, and its number, dropdown, slider and checkbox inputs carry ``id=UUID``;
its text input does not (Mantine gives it an id of its own), so the label of a
text box names nothing: a screen reader reads the box unnamed and a test cannot
find it by its label.  ``LABEL_SCRIPT`` (added to the page's ``<head>``) fixes
that in the browser: a label whose ``for`` names no element gives that id to
the one input of its row.  It only sets ids the page lacks, so it is a no-op
for a viser that does it itself.

``with_label_script(html)`` is pure; ``wrap(process_request)`` puts it in front
of viser's HTTP handler (``auth.serve`` does), for the page itself only.
"""

from __future__ import annotations

import gzip

LABEL_SCRIPT = b"""<script>
/* vitlctl: tie each <label for=ID> to its row's input when no element has that id (viser 1.1's text input). */
(() => {
  const tie = () => {
    for (const label of document.querySelectorAll("label[for]")) {
      const id = label.htmlFor;
      if (!id || document.getElementById(id)) continue;
      const row = label.parentElement?.parentElement?.parentElement;  /* label < text < label box < row */
      const inputs = row ? row.querySelectorAll("input:not([type=hidden]), textarea") : [];
      if (inputs.length === 1) inputs[0].id = id;
    }
  };
  let queued = false;
  const later = () => {
    if (!queued) {
      queued = true;
      setTimeout(() => { queued = false; tie(); }, 50);
    }
  };
  const start = () => new MutationObserver(later).observe(document.body, { childList: true, subtree: true });
  if (document.body) start(); else document.addEventListener("DOMContentLoaded", start);
})();
</script>
"""


def with_label_script(page: bytes) -> bytes:
    """``page`` (an HTML document) with ``LABEL_SCRIPT`` at the end of its ``<head>`` (unchanged without one)."""
    at = page.lower().find(b"</head>")
    if at < 0 or LABEL_SCRIPT in page:
        return page
    return page[:at] + LABEL_SCRIPT + page[at:]


def wrap(inner):
    """viser's ``process_request`` with the label script added to the HTML page it returns (gzip or not)."""
    cache: dict[tuple[int, str], bytes] = {}  # viser serves the same bytes each time: patch (and compress) once

    def process_request(connection, request):
        response = inner(connection, request) if inner is not None else None
        if response is None or not response.headers.get("Content-Type", "").startswith("text/html"):
            return response
        encoding = response.headers.get("Content-Encoding", "identity")
        key = (hash(response.body), encoding)
        body = cache.get(key)
        if body is None:
            if encoding == "gzip":
                body = gzip.compress(with_label_script(gzip.decompress(response.body)))
            elif encoding == "identity":
                body = with_label_script(response.body)
            else:  # an encoding we do not read: the page as viser made it
                body = response.body
            cache[key] = body
        response.body = body
        del response.headers["Content-Length"]  # websockets' Headers append on assignment
        response.headers["Content-Length"] = str(len(body))
        return response

    return process_request
