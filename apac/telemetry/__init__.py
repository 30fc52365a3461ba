"""Per-cycle telemetry: in-memory arrays for metrics and plots, streamed to MCAP as the run goes.

MCAP with JSON schemas is what Foxglove and PlotJuggler open. One message per control
cycle on topic ``/apac/joints`` (schema ``apac.JointsCycle``, each property with its unit):
``cycle``, ``t``, and per-joint lists ``q``, ``qdot``, ``current``, ``q_d``, ``error``,
``command``, ``fault``. Floats are written in their shortest round-trip form (orjson), so the
file is exact to the bit.

With :class:`McapExtras` (``apac run``, ``apac plant``), the file also holds what Foxglove's
panels use without any setup:

- a metadata record ``apac.run``: the config file and the config as loaded, the versions,
  the git commit, the fault-injection seed;
- ``/joint_states`` (schema ``sensor_msgs/msg/JointState``: ``name``, ``position`` [rad],
  ``velocity`` [rad/s], ``effort`` [N m] = h i, the motor torque), every cycle;
- ``/tf`` (schema ``foxglove.FrameTransforms``): every URDF link's pose in the root link's
  frame from Pinocchio forward kinematics, at most every 10 ms of simulated time;
- ``/robot_description`` (schema ``std_msgs/msg/String``) and an attachment: the URDF, so the
  3D panel draws the robot moving.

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
    JOINT_STATES_TOPIC,
    METADATA_NAME,
    PARAMS_SCHEMA,
    PARAMS_TOPIC,
    SCHEMA_NAME,
    STRING_SCHEMA,
    TF_PERIOD_S,
    TF_TOPIC,
    TOPIC,
    UNITS,
    URDF_TOPIC,
    _schema,
    _stamp,
)
from .writer import ChunkedWriter
from .writer_process import WRITER_TIMEOUT_S, WRITERS, writer_for_host

__all__ = [
    "FRAME_TRANSFORMS_SCHEMA", "JOINT_STATE_SCHEMA", "JOINT_STATES_TOPIC", "METADATA_NAME",
    "PARAMS_SCHEMA", "PARAMS_TOPIC", "SCHEMA_NAME", "STRING_SCHEMA", "TF_PERIOD_S", "TF_TOPIC",
    "TOPIC", "UNITS", "URDF_TOPIC", "WRITERS", "WRITER_TIMEOUT_S", "ChunkedWriter",
    "Kinematics", "McapExtras", "RunError", "RunRecorder", "_schema", "_stamp",
    "mcap_extras", "read_mcap_cycles", "read_mcap_stream", "recover_mcap", "versions",
    "writer_for_host",
]
