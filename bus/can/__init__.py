"""CAN for APAC-bus: one package per drive protocol, and what they share.

- ``apac/``, ``odrive/``, ``moteus/``: each protocol's sans-IO ``codec`` (frames in and out
  as exact bytes), its DBC where it has one (``apac_can.dbc`` with its generator
  ``make_dbc.py``; ``odrive_cansimple.dbc`` with ``make_dbc.py``; moteus frames are
  register-multiplexed and have none) and its ``port`` logic.
- shared: ``shell`` (the one receive thread of every port), ``errors`` (the one frame error),
  ``settings`` (``[transport.can]``), ``load`` / ``load_check`` (bus load and its check),
  ``buses`` (opening a python-can bus), ``supervisor`` (a distributed run's environment),
  ``drive_link`` (which protocol a joint speaks), ``vendor_run`` / ``vendor_ports`` (the
  ports of the vendor protocols), ``interfaces/zenoh_can`` (the python-can plug-in).
"""
