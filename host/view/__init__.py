"""``sparsepose view``: a live 3-D view in the browser of truth, host models and a device (docs/view.md).

Built on viser (pinned in pyproject.toml), whose web client ships inside its wheel. The modules:

* :mod:`.skeleton` — forward kinematics of a pose track, bones, per-joint error and its colours;
* :mod:`.sources` — the tracks a recording gives: truth, float and fake-quantised host models;
* :mod:`.slot` — the bounded latest-value slot between a producer thread and the view;
* :mod:`.feed` — live link figures (rate, latency percentiles, late/lost, CRC errors);
* :mod:`.producer` — the thread that streams a recording through a device;
* :mod:`.page` — the viser scene and controls; :mod:`.session` — the render loop; :mod:`.cli` — the command;
* ``--live``: :mod:`.tap` — the pass-through tap (a forwarding process between the device link and a pty
  or TCP endpoint); :mod:`.tapdecode` — its copies decoded (COBS, SLCAN: ISO-TP and raw CAN);
  :mod:`.livefeed` — requests matched to replies, the link figures; :mod:`.live` — the page and the command.
"""
