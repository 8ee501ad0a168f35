"""The operator's live view (``graphmap online --serve``): a web page served from the
laptop, updated by server push while the pass streams in. See ``graphmap.live.server``."""
