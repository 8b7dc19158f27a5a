"""What a fix of the fast fidelity's Sun-pointing slew would buy against the Basilisk traces.

A prototype, not the twin: it runs ``benchmarks/twin_fidelity.py --fast-only`` with the fast
fidelity's numpy path (``use_kernel = False``) and its Sun-pointing guidance replaced, in this
process only, by a quasi-static rate that keeps the wheels' gyroscopic torque. The fast path
takes the MRP loop with the body's inertia neglected, ``P omega = -K sigma_BR`` (an eigenaxis
slew); with the wheel momentum ``h_B`` the same balance is ``(P I - [h_B x]) omega = -K sigma_BR``
(BSK-RL's mrpFeedback has no wheel data, so nothing cancels ``omega x h``; here ``|h| / P`` is
about 2, which turns the rate some 60 deg off the eigenaxis and slows the slew). Each 60 s
substep is cut into ``--splits`` pieces, ``h_B = [BN] H_N`` with the interval's total momentum.
Nadir and inertial hold keep the fast path's guidance.

    .venv/bin/python benchmarks/fast_gyro_prototype.py [--splits 12]
"""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path

import numpy as np

import twin.engines.native as native
from twin.physics.attitude import (
    dcm_error_axis_angle,
    frame_rotation,
    matTvec,
    matvec,
    skew,
    slew_axis_angle,
)

ROOT = Path(__file__).resolve().parents[1]


def patch(splits: int) -> None:
    """Swap the prototype's guidance into :class:`twin.engines.native.NativeEngine` (this process)."""
    base_guide = native.NativeEngine._guide
    base_init = native.NativeEngine.__init__

    def init(self, *args, **kwargs):
        base_init(self, *args, **kwargs)
        self.use_kernel = False  # the compiled kernel has its own copy of the guidance

    def guide(self, BN, pointing, panel_B, sun_N, r_N, v_N, rate, dt, hold_BN):
        BN_f, omega_f, step_f = base_guide(self, BN, pointing, panel_B, sun_N, r_N, v_N, rate,
                                           dt, hold_BN)
        sun = (pointing != 2) & (pointing != 3)
        p, s = self.plant, self.state
        H_N = matTvec(s.BN, p.inertia * s.omega_B + s.wheel_speeds @ self._G.T)
        C, omega = BN.copy(), np.zeros_like(s.omega_B)
        for _ in range(splits):
            axis, angle = slew_axis_angle(panel_B, matvec(C, sun_N))
            sigma_BR = -axis * np.tan(angle / 4.0)[:, None]
            A = p.P * np.eye(3) - skew(matvec(C, H_N))
            omega = np.linalg.solve(A, (-p.K * sigma_BR)[..., None])[..., 0]
            w = np.linalg.norm(omega, axis=-1)
            C = frame_rotation(omega / np.maximum(w, 1e-300)[:, None], w * dt / splits) @ C
        _, turned = dcm_error_axis_angle(C @ np.swapaxes(BN, -1, -2))
        return (np.where(sun[:, None, None], C, BN_f), np.where(sun[:, None], omega, omega_f),
                np.where(sun, turned, step_f))

    native.NativeEngine.__init__ = init
    native.NativeEngine._guide = guide


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--splits", type=int, default=12, help="pieces per 60 s substep")
    args = ap.parse_args()
    patch(args.splits)
    print(f"fast fidelity, numpy path, prototype gyroscopic slew ({args.splits} splits per substep)")
    sys.argv = ["twin_fidelity.py", "--fast-only"]
    runpy.run_path(str(ROOT / "benchmarks" / "twin_fidelity.py"), run_name="__main__")


if __name__ == "__main__":
    main()
