"""The sandbox around one vendor plugin: the host process that loads it (``host``) and the
isolation the platform starts it in (``isolation``). See docs/sandbox.md."""
