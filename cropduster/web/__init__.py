"""The live map: the team, the estimate and the spray drawn in a browser, live or played back.

- ``state``: the schema of what the page shows (dataclasses -> JSON);
- ``server``: ``LiveMap``, the aiohttp page + WebSocket served from the planner's own loop;
- ``coverage``: the as-applied coverage grid built from positions and pump rates;
- ``feed``: ``LiveFeed``, the state built tick by tick from what the planner holds;
- ``tracks``: a run directory's tlogs read into per-vehicle time series on the mission clock;
- ``playback``: a finished run directory as a sequence of states for ``cropduster view``.
"""
