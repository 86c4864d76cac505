"""The graph tests' helpers: :mod:`spawner.harness` (shared with the benchmarks), under the name
the test modules import, and the tests' own checks of a run."""

import numpy as np

from spawner.harness import *  # noqa: F401,F403
from spawner.harness import PKG_SRC, PY, ROOT, SPAWN  # noqa: F401
from spawner.harness import __all__ as _harness_all

__all__ = [*_harness_all, "plant_replay_dev"]


def plant_replay_dev(z, n: int, dt: float) -> float:
    """max |x_{k+1} - (Ad x_k + Bd u_k)| / max |x| of a run.npz (steps followed by an event left
    out): the beam driven by the commands the simulator says it applied (run.npz ``u``), in real
    time each from its switch time (run.npz ``switch``, the previous command held until then)."""
    from sim.beam import state_space
    from sim.params import ModelSpec
    from sim.simulate import zoh
    A, B, _, _ = state_space(ModelSpec(n=n))
    Ad, Bd = zoh(A, B, dt)
    x = z["x"]
    if "switch" in z.files:
        from sim.plant import LinearPlant
        import json
        p = LinearPlant(ModelSpec(n=n), dt, x[0])
        h = json.loads(str(z["plant"])).get("actuator_period_s") if "plant" in z.files else None
        if h is not None:
            p.prepare_switch_grid(h)
        u = z["u"]
        held = np.vstack([np.zeros((1, n)), u[:-1]])
        pred = np.empty_like(x[1:])
        for k in range(len(u)):
            p.x, p.u_held = x[k].copy(), held[k]
            pred[k] = p.step(u[k], switch=z["switch"][k])
    else:
        pred = x[:-1] @ Ad.T + z["u"] @ Bd.T
    ev = {int(e[0]) for e in z["events"]}
    keep = np.array([k + 1 not in ev for k in range(len(pred))], dtype=bool)
    return float(np.max(np.abs(pred[keep] - x[1:][keep])) / np.max(np.abs(x)))
