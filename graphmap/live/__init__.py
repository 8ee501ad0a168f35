"""The operator's live view (``graphmap online --serve``): a web page served from the
laptop at the pit, updated by server push while the pass streams in.

- ``graphmap.live.feed``: what the page shows, as messages (no server, no asyncio);
- ``graphmap.live.server``: the aiohttp server, its Server-Sent Events, the static page
  (``static/``: index.html, live.js, live.css; plotly.min.js from the plotly package);
- ``graphmap.live.logger``: a stand-in for the probe's logger (a finished run written
  into a directory as the logger writes it), for demonstrations and tests of ``--follow``.

Imports point one way: live -> online (the estimator knows nothing of the page).
"""
