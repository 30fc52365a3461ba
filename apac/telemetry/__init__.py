"""Per-cycle telemetry: in-memory arrays for metrics and plots, streamed to MCAP as the run goes.

MCAP with JSON schemas is what Foxglove and PlotJuggler open; its chunks are zstd-compressed
(3.7x smaller). A message's log time is the run's start on the wall clock plus its simulated
time (``[telemetry] log_time = "wall"``: a viewer shows the run's date) or the simulated time
alone (``"sim"``); the offset is in the ``apac.run`` metadata (``log_time_offset_ns``). One
message per control cycle on topic ``/apac/joints`` (schema ``apac.JointsCycle``, each
property with its unit): ``cycle``, ``t``, and per-joint lists ``q``, ``qdot``, ``current``,
``q_d``, ``error``, ``command``, ``fault``. Floats are written in their shortest round-trip
form (orjson), so the file is exact to the bit.

With :class:`McapExtras` (``apac run``, ``apac plant``), the file also holds what Foxglove's
panels use without any setup:

- a metadata record ``apac.run``: the config file and the config as loaded, the versions,
  the git commit, the fault-injection seed;
- ``/joint_states`` (Foxglove's ``foxglove.JointStates``: per joint ``name``, ``position``
  [rad], ``velocity`` [rad/s], ``effort`` [N m] = h i, the motor torque), every cycle;
- ``/tf`` (``foxglove.FrameTransforms``): the URDF's tree, each moving joint's parent link
  -> child link transform (Pinocchio forward kinematics), at most every 10 ms of simulated
  time; ``/tf_static``: the fixed joints' transforms, once (latched);
- ``/robot_description`` (schema ``std_msgs/msg/String``, latched) and an attachment: the
  URDF, so the 3D panel draws the robot moving.

The package, one job a module: :mod:`.schemas` (topics, JSON schemas, units), :mod:`.writer`
(the MCAP chunk writer), :mod:`.extras` (metadata, URDF, kinematics), :mod:`.encoder` (the
file's records in order, the inline sink), :mod:`.writer_process` (the forked writer and its
shared memory), :mod:`.recorder` (:class:`RunRecorder`) and :mod:`.reader` (reading back,
recovery).
"""

from contract.errors import RunError

from .extras import Kinematics, McapExtras, mcap_extras, versions
from .reader import read_mcap_cycles, read_mcap_stream, recover_mcap
from .recorder import RunRecorder
from .schemas import (
    FRAME_TRANSFORMS_SCHEMA,
    JOINT_STATE_SCHEMA,
    JOINT_STATES_SCHEMA,
    JOINT_STATES_TOPIC,
    LATCHED,
    LOG_TIMES,
    METADATA_NAME,
    PARAMS_SCHEMA,
    PARAMS_TOPIC,
    SCHEMA_NAME,
    STRING_SCHEMA,
    TF_PERIOD_S,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TOPIC,
    UNITS,
    URDF_TOPIC,
    _schema,
    _stamp,
    joint_states,
)
from .writer import COMPRESSIONS, ChunkedWriter
from .writer_process import WRITER_TIMEOUT_S, WRITERS, wait_for_writers, writer_for_host

__all__ = [
    "COMPRESSIONS", "FRAME_TRANSFORMS_SCHEMA", "JOINT_STATES_SCHEMA", "JOINT_STATE_SCHEMA",
    "JOINT_STATES_TOPIC", "LATCHED", "LOG_TIMES", "METADATA_NAME", "PARAMS_SCHEMA",
    "PARAMS_TOPIC", "SCHEMA_NAME", "STRING_SCHEMA", "TF_PERIOD_S", "TF_STATIC_TOPIC",
    "TF_TOPIC", "TOPIC", "UNITS", "URDF_TOPIC", "WRITERS", "WRITER_TIMEOUT_S", "ChunkedWriter",
    "Kinematics", "McapExtras", "RunError", "RunRecorder", "_schema", "_stamp",
    "joint_states", "mcap_extras", "read_mcap_cycles", "read_mcap_stream", "recover_mcap",
    "versions", "wait_for_writers", "writer_for_host",
]
