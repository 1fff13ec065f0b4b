"""The activities of the synthetic generator: gait patterns (harmonics) and keyframe scripts.

Every generator has the signature ``gen(ctx, n) -> (n, C)`` channel array (see
:mod:`.synth_model`), starting and ending near the subject's standing pose ``ctx.stand``. Values are
anatomical degrees (positive = flexion, abduction, internal rotation), m/s and m. Per-subject style,
noise, joint limits and the conversion to quaternions are applied by :mod:`.synth`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from . import synth_model as sm
from .synth_model import CH_VF, CH_VS, CH_YAW, NJ, C, Pattern, eval_keys, eval_pattern, mirror, pose, ramp

# Channel groups: upper body (spine, neck, arms) and lower body (legs, pelvis, velocities).
_UPPER = np.zeros(C, dtype=bool)
for _j, _t in enumerate(sm.JOINT_TYPES):
    if _t in ("spine", "neck", "head", "clav", "shoulder", "elbow", "wrist"):
        _UPPER[3 * _j : 3 * _j + 3] = True
_LOWER = ~_UPPER
UPPER_CH = np.flatnonzero(_UPPER)
LOWER_CH = np.flatnonzero(_LOWER)

#: The standing pose (before per-subject style): relaxed arms, slightly soft knees.
STAND = pose(np.zeros(C), {"elbow.flex": 12, "shoulder.abd": 4, "knee.flex": 3, "hip.flex": 2,
                           "wrist.flex": 5, "elbow.pron": 10, "ankle.dorsi": 1})  # fmt: skip


@dataclass
class Ctx:
    """What a generator may use: randomness, rate, the subject's tempo and style, the repetition."""

    rng: np.random.Generator
    rate: float
    tempo: float  # cadence factor of the subject (1 = reference)
    stride: float  # stride length factor (height and style)
    style_rng_seed: tuple  # seeds the per-subject-per-activity pattern perturbation
    rep: int
    dominant: str  # "R" or "L"
    stand: np.ndarray

    # -- cyclic motion -------------------------------------------------------------------------------
    def cyclic(
        self,
        pattern: Pattern,
        n: int,
        freq: float,
        amp: float = 1.0,
        reverse: bool = False,
        rest: np.ndarray | None = None,
        fade_s: float = 0.8,
        override: Mapping[str, float] | None = None,
    ) -> np.ndarray:
        """``n`` frames of a periodic pattern at ``freq`` cycles/s with tempo, phase and amplitude noise."""
        rng, rate = self.rng, self.rate
        if n <= 0:
            return np.zeros((0, C))
        coef = pattern.perturbed(np.random.default_rng(self.style_rng_seed + (pattern.key,)))
        f = freq * self.tempo * rng.uniform(0.9, 1.1) * (1.0 + 0.05 * sm.smooth_noise(rng, n, 1, rate, 2.0)[:, 0])
        phase = np.cumsum(f) / rate + rng.random()
        if reverse:
            phase = -phase
        # Upper body lags or leads the legs a little, and varies on its own.
        phase_u = phase + 0.03 * sm.smooth_noise(rng, n, 1, rate, 1.5)[:, 0]
        x = np.empty((n, C))
        x[:, LOWER_CH] = eval_pattern(coef[:, LOWER_CH], phase)
        x[:, UPPER_CH] = eval_pattern(coef[:, UPPER_CH], phase_u)
        # Random amplitude modulation, correlated but not identical between the halves.
        nl = sm.smooth_noise(rng, n, 2, rate, 2.5)
        mod_l = amp * (1.0 + 0.10 * nl[:, 0])
        mod_u = amp * (1.0 + 0.18 * (0.5 * nl[:, 0] + 0.85 * nl[:, 1]))
        dc = coef[0].real
        x[:, LOWER_CH] = dc[LOWER_CH] + mod_l[:, None] * (x[:, LOWER_CH] - dc[LOWER_CH])
        x[:, UPPER_CH] = dc[UPPER_CH] + mod_u[:, None] * (x[:, UPPER_CH] - dc[UPPER_CH])
        x[:, [CH_VF, CH_VS]] *= self.stride * self.tempo
        x[:, sm.CH_VU] *= self.tempo
        if reverse:
            x[:, CH_VF] *= -1.0
        if override:
            for key, val in override.items():
                for ch, w, _ in sm.targets(key):
                    x[:, ch] = w * val + 2.0 * sm.smooth_noise(rng, n, 1, rate, 1.0)[:, 0]
        x[:, sm.CH_LIFT] = np.maximum(x[:, sm.CH_LIFT], 0.0)
        rest = self.stand if rest is None else rest
        k = min(int(fade_s * rate), n // 3)
        return ramp(x, rest, k)

    # -- keyframe scripts -------------------------------------------------------------------------------
    def keys(
        self, n: int, seq: Sequence[tuple[float, dict | np.ndarray]], vary: float = 1.0, close: bool = True
    ) -> np.ndarray:
        """Interpolate a script of ``(seconds to reach, pose)`` steps onto n frames.

        Each pose is a dict of channel keys (relative to the standing pose) or a channel vector;
        amplitude (±12 %), offsets (±3°) and timing (±20 %) vary per key.
        """
        rng = self.rng
        times, vals = [0.0], [self.stand]
        t = 0.0
        for dur, p in seq:
            v = pose(self.stand, p) if isinstance(p, dict) else np.asarray(p, dtype=float)
            dev = v - self.stand
            if vary:
                a_u, a_l = rng.uniform(1 - 0.12 * vary, 1 + 0.1 * vary, 2)
                dev[UPPER_CH] *= a_u
                dev[LOWER_CH] *= a_l
                jit = rng.normal(0.0, 3.0 * vary, C)
                jit[NJ:] = 0.0
                dev = dev + jit * (np.abs(dev) > 1e-9)
            t += max(dur, 0.05) * (rng.uniform(1 - 0.2 * vary, 1 + 0.2 * vary) / self.tempo)
            times.append(t)
            vals.append(self.stand + dev)
        if close:
            times.append(t + 0.6 / self.tempo)
            vals.append(self.stand)
        return eval_keys(np.array(times), np.array(vals), n, self.rate)

    def reps(
        self,
        n: int,
        one: Callable[[int], list],
        lead: list | None = None,
        tail: list | None = None,
        rep_s: float = 2.0,
        max_reps: int = 12,
    ) -> np.ndarray:
        """A script of repeated movements: as many as fit in n frames (at least one)."""
        lead, tail = lead or [], tail or []
        fixed = sum(d for d, _ in lead) + sum(d for d, _ in tail)
        count = int(np.clip(round((n / self.rate - fixed) / rep_s), 1, max_reps))
        seq = list(lead)
        for i in range(count):
            seq += one(i)
        seq += tail
        return self.keys(n, seq)

    def side(self, i: int = 0) -> str:
        """Alternate sides over repetitions, starting with the dominant side."""
        other = "L" if self.dominant == "R" else "R"
        return self.dominant if (self.rep + i) % 2 == 0 else other


def concat(ctx: Ctx, n: int, parts: list[tuple[float, Callable[[int], np.ndarray]]]) -> np.ndarray:
    """Split n frames over parts by weight and join them (each part starts and ends near standing)."""
    w = np.array([p[0] for p in parts], dtype=float)
    w = w * ctx.rng.uniform(0.85, 1.15, len(w))
    bounds = np.round(np.cumsum(np.concatenate([[0.0], w])) / w.sum() * n).astype(int)
    out = [fn(int(bounds[i + 1] - bounds[i])) for i, (_, fn) in enumerate(parts)]
    return np.concatenate([o for o in out if len(o)], axis=0) if n > 0 else np.zeros((0, C))


# -- gait patterns ------------------------------------------------------------------------------------------
WALK = Pattern("walk", {
    "hip.flex": [(0, 28), (0.12, 24), (0.3, 8), (0.5, -10), (0.6, -2), (0.75, 22), (0.88, 32)],
    "knee.flex": [(0, 4), (0.14, 17), (0.38, 5), (0.55, 25), (0.72, 62), (0.86, 30), (0.97, 4)],
    "ankle.dorsi": [(0, 0), (0.07, -6), (0.3, 6), (0.47, 11), (0.6, -16), (0.7, -6), (0.85, 2)],
    "toe.ext": [(0, 2), (0.4, 6), (0.54, 28), (0.64, 8), (0.8, 2)],
    "hip.abd": [(0, 1), (0.15, -4), (0.5, 0), (0.7, 4), (0.9, 2)],
    "hip.rot": [(0, 3), (0.3, -2), (0.6, -4), (0.85, 2)],
    "ankle.inv": [(0, 3), (0.2, -2), (0.6, 5)],
    "shoulder.flex": [(0, -14), (0.5, 16)], "elbow.flex": [(0, 12), (0.5, 26)],
    "shoulder.abd": 6, "elbow.pron": 10, "wrist.flex": 5,
    "pelvis.pitch": [(0, 3), (0.25, 1), (0.5, 3), (0.75, 1)],
    "pelvis.roll": [(0, 0), (0.15, -4), (0.4, 0), (0.65, 4), (0.9, 0)],
    "pelvis.yaw": [(0, 5), (0.5, -5)], "trunk.twist": [(0, -6), (0.5, 6)],
    "trunk.lat": [(0, 0), (0.15, -2), (0.65, 2)], "trunk.flex": 3, "neck.twist": [(0, 1), (0.5, -1)],
    "v.fwd": [(0, 1.35), (0.25, 1.25), (0.5, 1.35), (0.75, 1.25)],
})  # fmt: skip
JOG = Pattern("jog", {
    "hip.flex": [(0, 32), (0.15, 18), (0.35, -8), (0.5, 0), (0.7, 45), (0.88, 42)],
    "knee.flex": [(0, 18), (0.13, 38), (0.35, 15), (0.55, 75), (0.7, 95), (0.85, 50), (0.97, 20)],
    "ankle.dorsi": [(0, 2), (0.13, 18), (0.35, -22), (0.5, -12), (0.75, 5), (0.9, 5)],
    "toe.ext": [(0, 2), (0.3, 25), (0.42, 10), (0.6, 2)],
    "hip.abd": [(0, 0), (0.15, -4), (0.6, 4)],
    "shoulder.flex": [(0, -28), (0.5, 30)], "elbow.flex": [(0, 75), (0.5, 95)],
    "shoulder.abd": 10, "elbow.pron": 20, "trunk.flex": 7,
    "trunk.twist": [(0, -9), (0.5, 9)], "pelvis.yaw": [(0, 6), (0.5, -6)],
    "pelvis.pitch": [(0, 6), (0.25, 4), (0.5, 6), (0.75, 4)], "pelvis.roll": [(0.1, -5), (0.6, 5)],
    "neck.flex": -5, "lift": [(0, 0), (0.33, 0), (0.42, 0.07), (0.5, 0), (0.83, 0), (0.92, 0.07)],
    "v.fwd": 2.8,
})  # fmt: skip
SPRINT = Pattern("sprint", {
    "hip.flex": [(0, 50), (0.12, 30), (0.3, -12), (0.45, 5), (0.7, 75), (0.85, 65)],
    "knee.flex": [(0, 25), (0.1, 40), (0.28, 20), (0.5, 110), (0.65, 120), (0.82, 60), (0.95, 25)],
    "ankle.dorsi": [(0, -5), (0.1, 15), (0.28, -30), (0.45, -5), (0.7, 10), (0.9, 0)],
    "toe.ext": [(0, 0), (0.22, 30), (0.33, 10), (0.5, 0)],
    "shoulder.flex": [(0, -45), (0.5, 60)], "elbow.flex": [(0, 95), (0.5, 80)],
    "shoulder.abd": 12, "trunk.flex": 14, "trunk.twist": [(0, -10), (0.5, 10)], "pelvis.pitch": 10,
    "pelvis.yaw": [(0, 7), (0.5, -7)], "neck.flex": -8,
    "lift": [(0, 0), (0.27, 0), (0.38, 0.1), (0.5, 0), (0.77, 0), (0.88, 0.1)], "v.fwd": 6.5,
})  # fmt: skip
SIDE_STEP = Pattern("side_step", {
    "r_hip.abd": [(0, 2), (0.25, 18), (0.45, 10), (0.7, 3)],
    "l_hip.abd": [(0, 2), (0.3, 12), (0.5, 16), (0.75, 3)],
    "r_knee.flex": [(0, 5), (0.12, 30), (0.3, 8), (0.6, 8)],
    "l_knee.flex": [(0, 8), (0.4, 8), (0.6, 30), (0.8, 6)],
    "r_hip.flex": [(0, 5), (0.12, 20), (0.3, 5)], "l_hip.flex": [(0, 5), (0.6, 20), (0.8, 5)],
    "ankle.dorsi": [(0, 0), (0.15, 5), (0.3, -5)],
    "pelvis.roll": [(0, 0), (0.25, 4), (0.6, -3)], "trunk.lat": [(0, 0), (0.25, -3), (0.6, 2)],
    "shoulder.abd": [(0, 8), (0.5, 15)], "elbow.flex": 20,
    "v.side": [(0, -0.3), (0.25, -0.9), (0.5, -0.5), (0.75, -0.2)],
}, mode="same")  # fmt: skip
JACKS = Pattern("jacks", {
    "hip.abd": [(0, 2), (0.2, 10), (0.45, 20), (0.55, 20), (0.8, 8)],
    "knee.flex": [(0, 10), (0.1, 28), (0.25, 8), (0.45, 15), (0.6, 28), (0.75, 8), (0.95, 10)],
    "ankle.dorsi": [(0, -5), (0.1, 10), (0.25, -25), (0.5, 5), (0.6, 10), (0.75, -25)],
    "hip.flex": [(0, 5), (0.1, 15), (0.25, 3), (0.6, 15), (0.75, 3)],
    "shoulder.abd": [(0, 10), (0.5, 82)], "clav.elev": [(0, 0), (0.5, 28)],
    "shoulder.flex": [(0, 3), (0.5, 14)], "elbow.flex": [(0, 12), (0.5, 25)], "shoulder.rot": [(0, 0), (0.5, -20)],
    "lift": [(0, 0), (0.15, 0), (0.25, 0.08), (0.35, 0), (0.65, 0), (0.75, 0.08), (0.85, 0)],
}, mode="same")  # fmt: skip
CRAWL = Pattern("crawl", {
    "pelvis.pitch": [(0, 71), (0.25, 69), (0.5, 71), (0.75, 69)],
    "hip.flex": [(0, 83), (0.5, 60)], "knee.flex": [(0, 118), (0.25, 118), (0.5, 100), (0.75, 106)],
    "ankle.dorsi": -45, "shoulder.flex": [(0, 62), (0.5, 80)],
    "elbow.flex": [(0, 4), (0.25, 14), (0.5, 4)], "elbow.pron": 70, "wrist.flex": -55, "shoulder.abd": 8,
    "neck.flex": -30, "trunk.flex": -3, "trunk.twist": [(0, 4), (0.5, -4)], "pelvis.roll": [(0, 3), (0.5, -3)],
    "v.fwd": 0.35,
})  # fmt: skip
STAIRS_UP = Pattern("stairs_up", {
    "hip.flex": [(0, 62), (0.2, 45), (0.45, 8), (0.6, 15), (0.8, 62), (0.9, 68)],
    "knee.flex": [(0, 60), (0.25, 30), (0.45, 10), (0.6, 40), (0.75, 95), (0.9, 75)],
    "ankle.dorsi": [(0, 12), (0.3, 8), (0.55, -15), (0.7, 5), (0.9, 12)],
    "shoulder.flex": [(0, -10), (0.5, 12)], "elbow.flex": 18, "trunk.flex": 12, "pelvis.pitch": 8,
    "pelvis.yaw": [(0, 4), (0.5, -4)], "v.fwd": 0.3, "v.up": 0.19,
})  # fmt: skip
STAIRS_DOWN = Pattern("stairs_down", {
    "hip.flex": [(0, 25), (0.2, 20), (0.45, 10), (0.6, 10), (0.8, 35), (0.9, 30)],
    "knee.flex": [(0, 10), (0.15, 30), (0.45, 85), (0.65, 75), (0.8, 35), (0.95, 10)],
    "ankle.dorsi": [(0, -25), (0.1, 0), (0.45, 25), (0.6, -5), (0.85, -25)],
    "trunk.flex": 4, "shoulder.flex": [(0, -8), (0.5, 8)], "elbow.flex": 15, "v.fwd": 0.3, "v.up": -0.19,
})  # fmt: skip
HOP = Pattern("hop", {
    "r_knee.flex": [(0, 35), (0.2, 15), (0.4, 5), (0.6, 12), (0.8, 40)],
    "r_hip.flex": [(0, 30), (0.4, 10), (0.8, 30)], "r_ankle.dorsi": [(0, 20), (0.4, -30), (0.6, -10), (0.8, 20)],
    "l_hip.flex": 30, "l_knee.flex": 75, "l_ankle.dorsi": -20,
    "lift": [(0, 0), (0.35, 0), (0.55, 0.1), (0.75, 0)],
    "shoulder.abd": [(0, 20), (0.5, 30)], "elbow.flex": 40, "trunk.flex": [(0, 12), (0.5, 6)],
    "pelvis.pitch": [(0, 12), (0.5, 6)], "pelvis.roll": 4, "v.fwd": [(0, 0.2), (0.5, 1.2)],
}, mode="same")  # fmt: skip
ARM_CIRCLES = Pattern("arm_circles", {
    "shoulder.flex": [(0, 140), (0.25, 80), (0.5, 10), (0.75, 80)],
    "shoulder.abd": [(0, 35), (0.25, 70), (0.5, 15), (0.75, 5)],
    "elbow.flex": 10, "clav.elev": [(0, 20), (0.5, 0)], "shoulder.rot": [(0, -20), (0.5, 10)],
}, mode="same")  # fmt: skip

# Arm poses
TRAY = {"shoulder.flex": 25, "shoulder.abd": 10, "elbow.flex": 85, "elbow.pron": -60, "wrist.flex": -20}
GLASS = {"shoulder.flex": 18, "shoulder.abd": 8, "elbow.flex": 85, "elbow.pron": -10, "wrist.dev": 5}
SIT = {"pelvis.pitch": -8, "hip.flex": 88, "knee.flex": 88, "ankle.dorsi": 0, "trunk.flex": 12}
SIT_LEAN = {"pelvis.pitch": 35, "hip.flex": 95, "knee.flex": 80, "ankle.dorsi": 12, "trunk.flex": 22,
            "shoulder.flex": 25}  # fmt: skip


def _side_keys(spec: dict, side: str) -> dict:
    """Swap r_/l_ prefixes of a right-side-written spec for the left side (midline twists flip)."""
    if side == "R":
        return spec
    out = {}
    for k, v in spec.items():
        if k.startswith("r_"):
            out["l_" + k[2:]] = v
        elif k.startswith("l_"):
            out["r_" + k[2:]] = v
        elif k.split(".")[1] in ("lat", "twist") or k in ("pelvis.roll", "pelvis.yaw", "v.side"):
            out[k] = -v
        else:
            out[k] = v
    return out


def _with(a: dict, **kw) -> dict:
    d = dict(a)
    d.update({k.replace("__", "."): v for k, v in kw.items()})
    return d


# -- generators ------------------------------------------------------------------------------------------
def walk(ctx: Ctx, n: int) -> np.ndarray:
    return ctx.cyclic(WALK, n, 0.92)


def walk_slow(ctx: Ctx, n: int) -> np.ndarray:
    return ctx.cyclic(WALK, n, 0.68, amp=0.75)


def jog(ctx: Ctx, n: int) -> np.ndarray:
    return ctx.cyclic(JOG, n, 1.35)


def sprint(ctx: Ctx, n: int) -> np.ndarray:
    return concat(ctx, n, [(0.5, lambda m: ctx.cyclic(SPRINT, m, 1.9, fade_s=1.0)),
                           (0.5, lambda m: ctx.cyclic(WALK, m, 0.9))])  # fmt: skip


def walk_backwards(ctx: Ctx, n: int) -> np.ndarray:
    x = ctx.cyclic(WALK, n, 0.8, amp=0.8, reverse=True)
    x[:, CH_VF] *= 0.7
    return x


def walk_carry(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 2: walk with a glass of water in the dominant, the other, then both hands."""
    which = ("dom", "other", "both")[ctx.rep % 3]
    sides = {"dom": [ctx.dominant], "other": ["L" if ctx.dominant == "R" else "R"], "both": ["R", "L"]}[which]
    ov = {}
    for s in sides:
        for k, v in GLASS.items():
            ov[s.lower() + "_" + k] = v
    return ctx.cyclic(WALK, n, 0.85, amp=0.9, override=ov, rest=pose(ctx.stand, ov))


def side_steps(ctx: Ctx, n: int) -> np.ndarray:
    first = ctx.cyclic(SIDE_STEP, n // 2, 0.9)
    second = mirror(ctx.cyclic(SIDE_STEP, n - n // 2, 0.9))
    return np.concatenate([first, second]) if ctx.rep % 2 == 0 else np.concatenate([second, first])


def jumps(ctx: Ctx, n: int) -> np.ndarray:
    fwd = 1.6 if ctx.rep % 2 == 0 else 0.0

    def one(i: int) -> list:
        f = fwd * ctx.rng.uniform(0.6, 1.2)
        return [
            (0.45, {"hip.flex": 75, "knee.flex": 85, "ankle.dorsi": 28, "pelvis.pitch": 30, "trunk.flex": 20,
                    "shoulder.flex": -45, "elbow.flex": 20}),
            (0.2, {"hip.flex": 5, "knee.flex": 5, "ankle.dorsi": -35, "toe.ext": 45, "pelvis.pitch": 10,
                   "trunk.flex": 5, "shoulder.flex": 120, "elbow.flex": 20, "v.fwd": f, "lift": 0.05}),
            (0.2, {"hip.flex": 20, "knee.flex": 30, "ankle.dorsi": -20, "shoulder.flex": 90, "lift": 0.3,
                   "v.fwd": f}),
            (0.25, {"hip.flex": 60, "knee.flex": 70, "ankle.dorsi": 22, "pelvis.pitch": 25, "trunk.flex": 18,
                    "shoulder.flex": 40, "elbow.flex": 25}),
            (0.5, {"v.fwd": -0.3 * f}),
        ]  # fmt: skip

    return ctx.reps(n, one, rep_s=1.7)


def hops(ctx: Ctx, n: int) -> np.ndarray:
    x = ctx.cyclic(HOP, n, 1.3, fade_s=1.0)
    return mirror(x) if ctx.side() == "L" else x


def lunges(ctx: Ctx, n: int) -> np.ndarray:
    def one(i: int) -> list:
        p = _side_keys({"r_hip.flex": 85, "r_knee.flex": 95, "r_ankle.dorsi": 18, "l_hip.flex": -15,
                        "l_knee.flex": 65, "l_ankle.dorsi": -40, "l_toe.ext": 55, "pelvis.pitch": 5,
                        "trunk.flex": 2, "shoulder.abd": 8, "elbow.flex": 20}, ctx.side(i))  # fmt: skip
        mid = _side_keys({"r_hip.flex": 40, "r_knee.flex": 30, "l_knee.flex": 20, "v.fwd": 0.9}, ctx.side(i))
        back = _side_keys({"r_hip.flex": 35, "r_knee.flex": 35, "l_knee.flex": 25, "v.fwd": -0.9}, ctx.side(i))
        return [(0.45, mid), (0.45, p), (0.35, p), (0.45, back), (0.5, {})]

    return ctx.reps(n, one, rep_s=2.2)


def squats(ctx: Ctx, n: int) -> np.ndarray:
    def one(i: int) -> list:
        d = {"hip.flex": 105, "knee.flex": 110, "ankle.dorsi": 32, "pelvis.pitch": 35, "trunk.flex": 12,
             "shoulder.flex": 120, "elbow.flex": 10, "neck.flex": -15}  # fmt: skip
        return [(1.0, d), (0.3, d), (1.0, {}), (0.4, {})]

    return ctx.reps(n, one, rep_s=2.7)


def jumping_jacks(ctx: Ctx, n: int) -> np.ndarray:
    return ctx.cyclic(JACKS, n, 1.0, fade_s=0.6)


_SQUAT_LOW = {"hip.flex": 100, "knee.flex": 120, "ankle.dorsi": 30, "pelvis.pitch": 20, "trunk.flex": 15,
              "shoulder.flex": 40}  # fmt: skip
_FLOOR_SIT = {"pelvis.pitch": -30, "hip.flex": 70, "knee.flex": 100, "ankle.dorsi": 0, "trunk.flex": 25,
              "shoulder.flex": 30, "shoulder.abd": 25, "elbow.flex": 10}  # fmt: skip
_LIE = {"pelvis.pitch": -88, "hip.flex": 50, "knee.flex": 100, "ankle.dorsi": -10, "trunk.flex": 0,
        "shoulder.flex": 5, "shoulder.abd": 10, "neck.flex": 10}  # fmt: skip


def sit_ups(ctx: Ctx, n: int) -> np.ndarray:
    lead = [(1.0, _SQUAT_LOW), (1.0, _FLOOR_SIT), (1.2, _LIE)]
    tail = [(1.0, _FLOOR_SIT), (1.0, _SQUAT_LOW), (1.0, {})]

    def one(i: int) -> list:
        tw = 0.0 if ctx.rep % 2 == 0 else (28.0 if i % 2 == 0 else -28.0)
        up = {"pelvis.pitch": -40, "hip.flex": 98, "knee.flex": 100, "trunk.flex": 50, "neck.flex": 25,
              "shoulder.flex": 60, "elbow.flex": 20, "trunk.twist": tw, "ankle.dorsi": -10}  # fmt: skip
        return [(0.9, up), (0.9, _LIE), (0.3, _LIE)]

    return ctx.reps(n, one, lead=lead, tail=tail, rep_s=2.1)


def kicks(ctx: Ctx, n: int) -> np.ndarray:
    def one(i: int) -> list:
        s = ctx.side(i)
        wind = {"l_knee.flex": 15, "l_hip.flex": 10, "r_hip.flex": -20, "r_knee.flex": 85, "r_ankle.dorsi": -30,
                "trunk.flex": -5, "trunk.twist": -8, "l_shoulder.abd": 40, "r_shoulder.flex": 30,
                "r_shoulder.abd": 20, "v.fwd": 0.8}  # fmt: skip
        kick = {
            "r_hip.flex": 65,
            "r_knee.flex": 15,
            "r_ankle.dorsi": -35,
            "l_knee.flex": 18,
            "l_hip.flex": 15,
            "trunk.flex": 8,
            "trunk.twist": 8,
            "shoulder.abd": 35,
            "l_shoulder.flex": -20,
            "v.fwd": 0.4,
        }
        follow = {"r_hip.flex": 75, "r_knee.flex": 30, "r_ankle.dorsi": -20, "l_knee.flex": 15,
                  "trunk.flex": 5, "shoulder.abd": 25}  # fmt: skip
        return [(0.5, _side_keys(wind, s)), (0.15, _side_keys(kick, s)), (0.3, _side_keys(follow, s)),
                (0.6, {"v.fwd": -0.6}), (0.4, {})]  # fmt: skip

    return ctx.reps(n, one, rep_s=2.4)


def throws(ctx: Ctx, n: int) -> np.ndarray:
    def one(i: int) -> list:
        s = ctx.side(i)
        wind = {"r_shoulder.abd": 80, "r_shoulder.rot": -75, "r_elbow.flex": 95, "r_shoulder.flex": -10,
                "trunk.twist": -25, "trunk.lat": 8, "l_shoulder.flex": 60, "l_elbow.flex": 30,
                "l_hip.flex": 25, "l_knee.flex": 20, "r_knee.flex": 10, "pelvis.yaw": -20}  # fmt: skip
        rel = {"r_shoulder.abd": 70, "r_shoulder.rot": 30, "r_elbow.flex": 25, "r_shoulder.flex": 60,
               "trunk.twist": 20, "trunk.flex": 15, "l_shoulder.flex": 10, "l_elbow.flex": 60,
               "l_hip.flex": 30, "l_knee.flex": 25, "pelvis.yaw": 15}  # fmt: skip
        fol = {"r_shoulder.flex": 50, "r_shoulder.abd": 10, "r_shoulder.rot": 40, "r_elbow.flex": 35,
               "trunk.flex": 25, "trunk.twist": 15, "pelvis.yaw": 20, "pelvis.pitch": 10, "l_hip.flex": 25,
               "l_knee.flex": 20}  # fmt: skip
        return [(0.6, _side_keys(wind, s)), (0.15, _side_keys(rel, s)), (0.4, _side_keys(fol, s)),
                (0.8, {}), (0.3, {})]  # fmt: skip

    return ctx.reps(n, one, rep_s=2.4)


def crawling(ctx: Ctx, n: int) -> np.ndarray:
    kneel = {"pelvis.pitch": 30, "hip.flex": 40, "knee.flex": 100, "ankle.dorsi": -35, "trunk.flex": 20,
             "shoulder.flex": 40, "neck.flex": -10}  # fmt: skip
    four = {"pelvis.pitch": 70, "hip.flex": 71, "knee.flex": 108, "ankle.dorsi": -45, "shoulder.flex": 71,
            "elbow.flex": 8, "elbow.pron": 70, "wrist.flex": -55, "neck.flex": -30, "trunk.flex": -3}  # fmt: skip
    rest = pose(ctx.stand, four)
    down = int(min(2.5 * ctx.rate, n * 0.25))
    up = int(min(2.5 * ctx.rate, n * 0.25))
    a = ctx.keys(down, [(1.0, _SQUAT_LOW), (0.8, kneel), (0.8, four)], vary=0.5, close=False)
    b = ctx.cyclic(CRAWL, n - down - up, 0.45, rest=rest, fade_s=0.6)
    c = ctx.keys(up, [(0.01, four), (0.8, kneel), (0.8, _SQUAT_LOW), (0.8, {})], vary=0.5)
    return _join([a, b, c], ctx.rate)


def _join(parts: list[np.ndarray], rate: float, blend_s: float = 0.3) -> np.ndarray:
    """Concatenate parts, cross-fading each boundary's jump away over ``blend_s`` after it."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return np.zeros((0, C))
    out = [parts[0]]
    for p in parts[1:]:
        jump = out[-1][-1] - p[0]
        k = min(int(blend_s * rate), len(p))
        w = 1.0 - sm.smoothstep(np.arange(len(p)) / max(k, 1))
        out.append(p + w[:, None] * jump)
    return np.concatenate(out)


def _sit_down(turn: float) -> list:
    return [(0.8, {"pelvis.yaw": turn * 0.5, "hip.flex": 15, "knee.flex": 15}), (0.8, {"pelvis.yaw": turn}),
            (0.8, _with(SIT_LEAN, pelvis__yaw=turn)), (0.8, _with(SIT, pelvis__yaw=turn))]  # fmt: skip


def _stand_up(turn: float) -> list:
    return [(0.8, _with(SIT_LEAN, pelvis__yaw=turn)), (0.8, {"pelvis.yaw": turn, "hip.flex": 10}),
            (0.8, {"pelvis.yaw": turn * 0.5}), (0.6, {})]  # fmt: skip


def sit_stand(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 10: take a magazine, sit down, read, stand up, put it away."""
    turn = float(ctx.rng.choice([-1, 1]) * ctx.rng.uniform(120, 180))
    r = ctx.dominant.lower()
    reach = {f"{r}_shoulder.flex": 60, f"{r}_elbow.flex": 30, "trunk.flex": 25, "pelvis.pitch": 15,
             "hip.flex": 15}  # fmt: skip
    hold = {f"{r}_shoulder.flex": 20, f"{r}_elbow.flex": 90}
    read = _with(
        SIT,
        pelvis__yaw=turn,
        shoulder__flex=30,
        elbow__flex=115,
        elbow__pron=-30,
        neck__flex=25,
        trunk__flex=18,
        wrist__flex=-10,
    )
    page = _with(read, **{f"{r}_shoulder__flex": 40, f"{r}_elbow__flex": 95, f"{r}_elbow__pron": 20})
    body_n = max(0.0, n / ctx.rate - 14.0)
    reads = []
    for _ in range(int(np.clip(body_n / 2.5, 1, 20))):
        reads += [(1.5, read), (0.5, page), (0.5, read)]
    seq = [(0.8, reach), (0.6, hold)] + [
        (d, _with(p, **hold) if isinstance(p, dict) else p) for d, p in _sit_down(turn)
    ]
    seq += reads + _stand_up(turn) + [(0.8, reach), (0.6, {})]
    return ctx.keys(n, seq)


def drink_seated(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 12: take a glass, fill it, drink it seated."""
    h = ctx.dominant if ctx.rep % 3 != 2 else ("L" if ctx.dominant == "R" else "R")
    r, o = h.lower(), ("l" if h == "R" else "r")
    base = dict(SIT)
    reach = _with(base, **{f"{r}_shoulder__flex": 45, f"{r}_elbow__flex": 35, "trunk__flex": 20})
    hold = _with(base, **{f"{r}_shoulder__flex": 20, f"{r}_elbow__flex": 85})
    pour = _with(hold, **{f"{o}_shoulder__flex": 40, f"{o}_elbow__flex": 60, f"{o}_elbow__pron": 60})
    drink = _with(base, **{f"{r}_shoulder__flex": 35, f"{r}_shoulder__abd": 25, f"{r}_elbow__flex": 140,
                           f"{r}_elbow__pron": -20, "neck__flex": -20})  # fmt: skip
    sips = []
    for _ in range(int(np.clip((n / ctx.rate - 12) / 4.0, 1, 12))):
        sips += [(1.0, drink), (1.5, drink), (1.0, hold), (0.6, hold)]
    seq = [(1.2, SIT_LEAN), (1.0, SIT), (0.8, reach), (0.6, hold), (1.0, pour), (1.0, pour), (0.8, hold)]
    seq += sips + [(0.8, reach), (0.6, SIT), (1.0, SIT_LEAN), (0.8, {})]
    return ctx.keys(n, seq)


def coat(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 13: put on a coat and take it off."""
    steps = [
        {"r_shoulder.flex": 50, "trunk.flex": 20, "r_elbow.flex": 20},
        {"r_shoulder.flex": 20, "r_shoulder.abd": 25, "r_elbow.flex": 20, "l_shoulder.flex": 40, "l_elbow.flex": 90},
        {"l_shoulder.flex": -45, "l_shoulder.abd": 40, "l_shoulder.rot": -60, "l_elbow.flex": 30,
         "trunk.twist": 20, "r_shoulder.flex": 30, "r_elbow.flex": 60},
        {"l_shoulder.flex": -55, "l_shoulder.abd": 30, "l_elbow.flex": 40, "l_shoulder.rot": 30,
         "clav.elev": 15, "trunk.twist": 10},
        {"clav.elev": 25, "shoulder.flex": 10, "shoulder.abd": 10},
        {"shoulder.flex": 30, "elbow.flex": 110, "shoulder.rot": 30, "neck.flex": 20},
        {"shoulder.flex": 15, "elbow.flex": 100, "shoulder.rot": 40, "neck.flex": 30, "trunk.flex": 10},
        {"clav.elev": 20, "shoulder.flex": -40, "shoulder.abd": 25, "elbow.flex": 30, "clav.protr": -15},
        {"r_shoulder.flex": -50, "r_elbow.flex": 60, "l_shoulder.flex": 40, "l_elbow.flex": 70,
         "trunk.twist": -15},
        {"l_shoulder.flex": -40, "l_elbow.flex": 40, "r_shoulder.flex": 40, "r_elbow.flex": 80, "trunk.twist": 15},
        {"r_shoulder.flex": 30, "r_elbow.flex": 80},
    ]  # fmt: skip
    seq: list = []
    cycles = int(np.clip((n / ctx.rate) / 14.0, 1, 6))
    for _ in range(cycles):
        seq += [(ctx.rng.uniform(0.8, 1.6), s) for s in steps]
    return ctx.keys(n, seq)


def arm_exercises(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 14: comb hair, scratch back, touch toes, arm circles backward and forward."""
    r = ctx.dominant.lower()
    comb_a = {f"{r}_shoulder.flex": 70, f"{r}_shoulder.abd": 70, f"{r}_shoulder.rot": -40, f"{r}_elbow.flex": 130,
              "neck.flex": 5}  # fmt: skip
    comb_b = _with(comb_a, **{f"{r}_shoulder__flex": 85, f"{r}_elbow__flex": 140, f"{r}_shoulder__abd": 60})
    scratch = {f"{r}_shoulder.flex": -40, f"{r}_shoulder.rot": 70, f"{r}_elbow.flex": 100,
               f"{r}_shoulder.abd": 15}  # fmt: skip
    scratch_b = _with(scratch, **{f"{r}_elbow__flex": 120})
    toes = {"pelvis.pitch": 65, "hip.flex": 65, "trunk.flex": 70, "neck.flex": 20, "shoulder.flex": 80,
            "knee.flex": 2, "elbow.flex": 5}  # fmt: skip

    def p1(m: int) -> np.ndarray:
        return ctx.keys(
            m,
            [
                (0.8, comb_a),
                (0.5, comb_b),
                (0.5, comb_a),
                (0.5, comb_b),
                (0.5, comb_a),
                (0.8, scratch),
                (0.4, scratch_b),
                (0.4, scratch),
                (0.4, scratch_b),
                (0.8, {}),
            ],
        )

    def p2(m: int) -> np.ndarray:
        return ctx.keys(m, [(1.5, toes), (1.0, toes), (1.5, {})])

    def p3(m: int) -> np.ndarray:
        return np.concatenate(
            [
                ctx.cyclic(ARM_CIRCLES, m // 2, 0.7, fade_s=0.7),
                ctx.cyclic(ARM_CIRCLES, m - m // 2, 0.7, reverse=True, fade_s=0.7),
            ]
        )

    return concat(ctx, n, [(0.35, p1), (0.25, p2), (0.4, p3)])


def kneeling(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 15: kneel down and tie the shoelaces (alternating sides over repetitions)."""
    s = ctx.side()
    kneel = _side_keys({"pelvis.pitch": 10, "r_hip.flex": 100, "r_knee.flex": 100, "r_ankle.dorsi": 10,
                        "l_hip.flex": -5, "l_knee.flex": 80, "l_ankle.dorsi": -40, "l_toe.ext": 50,
                        "trunk.flex": 20}, s)  # fmt: skip
    tie = _with(
        kneel,
        pelvis__pitch=25,
        trunk__flex=55,
        shoulder__flex=75,
        elbow__flex=50,
        neck__flex=25,
        wrist__flex=20,
        **{("r" if s == "R" else "l") + "_hip__flex": 115, ("l" if s == "R" else "r") + "_hip__flex": 20},
    )
    tie_b = _with(tie, elbow__flex=65, shoulder__flex=70)
    step = _side_keys({"r_hip.flex": 40, "r_knee.flex": 40, "l_knee.flex": 30, "trunk.flex": 10}, s)
    ties = []
    for _ in range(int(np.clip((n / ctx.rate - 7) / 1.2, 1, 30))):
        ties += [(0.6, tie), (0.6, tie_b)]
    return ctx.keys(n, [(0.7, step), (1.0, kneel)] + ties + [(0.8, kneel), (0.9, step), (0.6, {})])


def pick_up(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 11: take a tray, walk with it, put it on the floor, stand up, pick it up again."""
    down = {"pelvis.pitch": 45, "hip.flex": 95, "knee.flex": 95, "ankle.dorsi": 25, "trunk.flex": 35,
            "shoulder.flex": 95, "elbow.flex": 15, "neck.flex": 15, "elbow.pron": -40}  # fmt: skip
    tray = pose(ctx.stand, TRAY)

    def take(m: int) -> np.ndarray:
        return ctx.keys(m, [(0.8, _with(TRAY, trunk__flex=20, shoulder__flex=50)), (0.6, TRAY), (0.3, TRAY)])

    def walking(m: int) -> np.ndarray:
        return ctx.cyclic(WALK, m, 0.8, amp=0.85, override=TRAY, rest=tray)

    def place(m: int) -> np.ndarray:
        return ctx.keys(
            m,
            [
                (0.3, TRAY),
                (1.3, down),
                (0.5, down),
                (1.2, {}),
                (1.0, {}),
                (1.3, down),
                (0.5, down),
                (1.2, TRAY),
                (0.5, TRAY),
            ],
        )

    def carry_rest(m: int) -> np.ndarray:
        return ctx.keys(m, [(0.3, TRAY), (1.0, TRAY), (1.0, {})])

    x = concat(ctx, n, [(0.12, take), (0.33, walking), (0.4, place), (0.15, carry_rest)])
    return _smooth_joins(x, ctx.rate)


def _smooth_joins(x: np.ndarray, rate: float) -> np.ndarray:
    """Low-pass the angle channels a little (hides small jumps where script parts meet)."""
    k = max(int(0.08 * rate), 1)
    if len(x) <= 2 * k:
        return x
    pad = np.pad(x, ((k, k), (0, 0)), mode="edge")
    cs = np.cumsum(np.concatenate([np.zeros((1, x.shape[1])), pad]), axis=0)
    return (cs[2 * k + 1 :] - cs[: -(2 * k + 1)]) / (2 * k + 1)


def stairs(ctx: Ctx, n: int) -> np.ndarray:
    """Trial 16: ascend, turn around, descend."""
    a = ctx.cyclic(STAIRS_UP, int(n * 0.42), 0.55)
    t_n = int(n * 0.16)
    turn = float(ctx.rng.choice([-1, 1]) * 180.0)
    t = ctx.keys(t_n, [(0.6, {"hip.flex": 20, "knee.flex": 20, "pelvis.yaw": turn * 0.33}),
                       (0.6, {"pelvis.yaw": turn * 0.66, "l_hip.flex": 20, "l_knee.flex": 25}),
                       (0.6, {"pelvis.yaw": turn})], vary=0.5)  # fmt: skip
    t[:, CH_YAW] = np.linspace(0, turn, len(t)) if len(t) else t[:, CH_YAW]
    d = ctx.cyclic(STAIRS_DOWN, n - len(a) - t_n, 0.6)
    d[:, CH_YAW] += turn
    return np.concatenate([a, t, d])


GENERATORS: dict[str, Callable[[Ctx, int], np.ndarray]] = {
    "walk": walk, "jog": jog, "sprint": sprint, "walk_carry": walk_carry, "walk_slow": walk_slow,
    "walk_backwards": walk_backwards, "side_steps": side_steps, "jumps": jumps, "hops": hops,
    "lunges": lunges, "squats": squats, "jumping_jacks": jumping_jacks, "sit_ups": sit_ups, "kicks": kicks,
    "throws": throws, "crawling": crawling, "sit_stand": sit_stand, "pick_up": pick_up,
    "drink_seated": drink_seated, "coat": coat, "arm_exercises": arm_exercises, "kneeling": kneeling,
    "stairs": stairs,
}  # fmt: skip
#: Activities that travel: the whole body turns around every ~10 m (the lab's walkway).
LOCOMOTION = frozenset({"walk", "jog", "sprint", "walk_carry", "walk_slow", "walk_backwards", "pick_up"})
