"""A buffer read by compiled code at its address: the agent's compiled cycle
(``joint_agent.hot``) and the plant's kernels (``plant_sim.kernels``) take their work buffers
as ints, read through :func:`numba.carray` (an array argument costs each call a MemInfo made
and freed, some 400 instructions; an int is unboxed in a few tens)."""

from __future__ import annotations

from typing import Any

from numba import types
from numba.extending import intrinsic


def pointer_at(element: Any) -> Any:
    """A numba intrinsic ``pointer(address)``: the pointer to ``element``s (a numba type,
    e.g. ``numba.types.float64``) at ``address`` (an int), for ``numba.carray``."""

    @intrinsic
    def pointer(_typingctx: Any, address: Any) -> tuple[Any, Any]:  # (numba: typing context first)
        sig = types.CPointer(element)(types.int64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:  # noqa: ARG001
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return pointer
