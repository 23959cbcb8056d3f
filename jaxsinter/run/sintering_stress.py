"""The sintering stress of a configuration, measured from the engine's linear response.

The rate problem is linear in the applied stress, so at a fixed configuration the volumetric
strain rate is affine in a hydrostatic tension sigma: e_v(sigma) = e_v(0) (1 - sigma / Sigma_s).
Sigma_s (Pa) is the tension that stops densification of that configuration (docs/physics.md 7.1),
measured here from one step of each state at tension 0 and at ``probe_Pa``:

    Sigma_s = -e_v(0) probe / (e_v(probe) - e_v(0)),   e_v per unit Theta.
"""
from __future__ import annotations

import numpy as np

from .control import CellControl, StopCondition
from .simulate import simulate_batch


def sintering_stress(packings, params, schedule, states, ever_keys, options=None, probe_Pa: float = 1e5) -> np.ndarray:
    """(K,) Sigma_s (Pa) of K engine states (``states[k]`` of ``packings[k]``, resumed exactly with
    its ``ever_keys[k]``) under parameters ``params`` and ``schedule``; ``options``: StepOptions."""
    cells = [CellControl(stress_Pa=(s,) * 3 + (0.0,) * 3) for s in (0.0, float(probe_Pa))]
    m = 2 * len(states)
    kw = {} if options is None else dict(options=options)
    runs = simulate_batch([pk for pk in packings for _ in cells], [params] * m, [schedule] * m, cells * len(states),
                          StopCondition(density=0.99, max_steps=2), initial_states=[st for st in states for _ in cells],
                          initial_ever_keys=[k for k in ever_keys for _ in cells], **kw)
    out = []
    for k in range(len(states)):
        ev = []
        for r in runs[2 * k:2 * k + 2]:
            o = r.observables
            e = o["strain_xx"] + o["strain_yy"] + o["strain_zz"]
            ev.append(float((e[1] - e[0]) / (o["theta"][1] - o["theta"][0])))
        out.append(-ev[0] * float(probe_Pa) / (ev[1] - ev[0]))
    return np.array(out)
