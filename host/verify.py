"""``sparsepose verify``: prove that a device computes what the model computes.

Checks, in order: the device's model signature equals the model file's (else a clear refusal);
every test frame's device pose equals the golden integer model's bit for bit; the device poses are
within ``tolerance_deg`` of the float model (quaternion angle; joint position delta reported); the
link was healthy (CRC errors, retries, timeouts reported); for a model with motion features, or
with ``smooth`` (the device's stream output smoother on), one trial streamed through STREAM_FRAME
equals the golden model with the golden history (and the golden smoother) bit for bit
(:mod:`.verify_stream`, the result's ``stream`` block). docs/protocol.md 6.1 has the JSON schema.
"""

from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import Q_ONE

from . import protocol as P
from .client import DeviceBusy, DeviceClient, DeviceRejected

DEFAULT_TOLERANCE_DEG = 5.0


@dataclass
class CheckFrames:
    world: np.ndarray  # (N, 23, 4) float world orientations
    offsets: np.ndarray  # (N, 23, 3) segment offsets for forward kinematics
    source: str
    trial: np.ndarray | None = None  # (T, 23, 4) contiguous frames of one trial, in time order (stream check)
    rate_hz: float = 0.0  # the trial's frame rate


def signature_mismatch(model, info: P.DeviceInfo) -> list[str]:
    """Differences between a model file and a device's INFO (empty when they match)."""
    diffs = []
    if info.model_hash != model.content_hash:
        diffs.append(f"model hash: device {info.model_hash[:16]}…, file {model.content_hash[:16]}…")
    if info.kind != model.kind:
        diffs.append(f"kind: device {info.kind}, file {model.kind}")
    if tuple(info.sensor_segments) != tuple(model.config.segments):
        diffs.append(f"sensors: device {','.join(info.sensor_segments)}, file {','.join(model.config.segments)}")
    if info.pelvis_inclination != bool(model.pelvis_inclination):
        diffs.append("pelvis inclination feature differs")
    if info.q_frac_bits != 14:
        diffs.append(f"Q format: device Q{info.q_frac_bits}, file Q14")
    return diffs


def load_check_frames(model, data: str | None, frames: int, seed: int = 0) -> CheckFrames:
    """A held-out slice of ``data`` (subjects the model was not trained on, when there are any), or
    synthetic movement generated for the check."""

    if data:
        from sparsepose.core.dataset import load

        ds = load(data)
        trained = set(model.meta.get("training_subjects", []))
        subj = ds.frame_subject()
        held = [i for i, s in enumerate(ds.subjects) if s not in trained]
        idx = np.flatnonzero(np.isin(subj, held)) if held else np.arange(ds.frames)
        what = "held-out subjects " + ",".join(ds.subjects[i] for i in held) if held else "all subjects"
        if len(idx) == 0:
            raise SparseposeError(f"{data} has no frames")
        pick = idx[np.linspace(0, len(idx) - 1, min(frames, len(idx))).round().astype(int)]
        first = next(t for t in ds.trials if t.subject == subj[idx[0]] and t.start <= idx[0] < t.stop)
        return CheckFrames(
            np.asarray(ds.quat[pick], dtype=np.float64),
            np.asarray(ds.offsets[subj[pick]]),
            f"{data} ({what}, {len(pick)} frames)",
            np.asarray(ds.quat[first.start : min(first.stop, first.start + frames)], dtype=np.float64),
            float(ds.frame_rate),
        )
    from sparsepose.core import toy

    ds = toy.generate(subjects=1, frames_per_subject=max(frames, 2), seed=1000 + seed)
    pick = np.arange(min(frames, ds.frames))
    t0 = ds.trials[0]
    return CheckFrames(
        np.asarray(ds.quat[pick], dtype=np.float64),
        np.asarray(ds.offsets[ds.frame_subject()[pick]]),
        f"generated movement (toy generator, seed {1000 + seed}, {len(pick)} frames)",
        np.asarray(ds.quat[t0.start : min(t0.stop, t0.start + frames)], dtype=np.float64),
        float(ds.frame_rate),
    )


def _code_name(code: int) -> str:
    try:
        return P.ErrorCode(code).name
    except ValueError:
        return f"code {code}"


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x) * 1e3, q)) if x else float("nan")


def verify(
    client: DeviceClient,
    model,
    frames: CheckFrames,
    tolerance_deg: float = DEFAULT_TOLERANCE_DEG,
    pings: int = 20,
    progress: bool = False,
    prepare=None,
    smooth: int = 0,
) -> dict:
    """``prepare(im) -> (inputs Q14, golden poses, float poses, kept frame indices)`` replaces the
    calibrated-segment inputs (``--raw-sensors``: host/calibrate.py prepare_raw); ``smooth``: the
    stream check also runs for a model without motion, with the device's output smoother on (that
    many filters in series, 1 or 2)."""
    if smooth and prepare is not None:
        raise SparseposeError(
            "--smooth checks the stream of calibrated segments; it does not combine with --raw-sensors"
        )
    from sparsepose.codegen import golden
    from sparsepose.core.kinematics import joint_positions
    from sparsepose.core.quaternion import angle_between

    if not (np.isfinite(tolerance_deg) and 0.0 <= tolerance_deg <= 180.0):
        raise SparseposeError(f"--tolerance-deg must be a number of degrees in 0..180, not {tolerance_deg}")
    info = client.hello()
    diffs = signature_mismatch(model, info)
    if diffs:
        raise SparseposeError(
            f"the device at {client.url} runs another model than {model.meta.get('path', 'the model file')}: "
            + "; ".join(diffs)
            + " — flash/start the device with this model"
        )
    # A stream left running (a killed `sparsepose stream`) makes every INFER an ERROR BUSY: stop it
    # first and say so, rather than compare unanswered frames with the golden model.
    client.ensure_idle()
    im = golden.integer_model(model)
    if prepare is None:
        sensors = golden.sensors_from_world(im, frames.world)
        codes = golden.validate(sensors.astype(np.int64))
        keep = np.flatnonzero(codes == golden.SP_OK)
    else:
        sensors, expected, floats, keep = prepare(im)
    sensors, world, offsets = sensors[keep] if prepare is None else sensors, frames.world[keep], frames.offsets[keep]
    if len(sensors) == 0:
        raise SparseposeError("no valid test frames (every frame has an invalid sensor quaternion)")
    if prepare is None:
        expected = golden.infer(im, sensors)
        floats = model.predict(world)

    ping_rtt = [client.ping(bytes(range(16))) for _ in range(pings)]
    n = len(sensors)
    device = np.zeros((n, 23, 4), dtype=np.int16)
    rtt, cycles = [], []
    failures: list[str] = []
    device_errors = 0
    answered = np.zeros(n, dtype=bool)  # frames the device answered with a pose
    rejected: list[tuple[int, DeviceRejected]] = []
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="verify", unit="frame", leave=False)
    t_start = time.perf_counter()
    for i in it:
        t0 = time.perf_counter()
        try:
            pose = client.infer(sensors[i])
        except DeviceBusy as exc:  # another client started a stream during the check
            raise SparseposeError(
                f"{exc} (at test frame {i} of {n}, after {i} answered; nothing was compared)"
            ) from exc
        except DeviceRejected as exc:
            device_errors += 1
            rejected.append((i, exc))
            continue
        rtt.append(time.perf_counter() - t0)
        device[i] = pose.pose
        answered[i] = True
        cycles.append(pose.cycles)
    elapsed = time.perf_counter() - t_start

    if rejected:  # the cause is the device's error replies: never counted as pose mismatches
        replies = Counter(_code_name(exc.error.code) for _, exc in rejected)
        failures.append(
            f"{len(rejected)} of {n} INFER requests got an ERROR reply ("
            + ", ".join(f"{k} x{v}" for k, v in sorted(replies.items()))
            + f"; first: frame {rejected[0][0]}: {rejected[0][1]}); those frames were not compared"
        )
    # Compared: the answered frames only. Nothing answered proves nothing: not bit-exact, NaN angles.
    mismatch = np.any(device != expected, axis=(1, 2)) & answered
    bit_exact = bool(answered.any()) and not bool(np.any(mismatch))
    dq = device.astype(np.float64) / Q_ONE
    dq /= np.maximum(np.linalg.norm(dq, axis=-1, keepdims=True), 1e-12)
    ang = np.rad2deg(angle_between(dq, floats))[answered]
    pos_dev = joint_positions(dq, offsets)[answered]
    pos_flt = joint_positions(floats, offsets)[answered]
    delta_cm = float(np.mean(np.linalg.norm(pos_dev - pos_flt, axis=-1)) * 100.0) if len(ang) else float("nan")
    max_ang = float(np.max(ang)) if len(ang) else float("nan")
    if np.any(mismatch):
        first = int(np.flatnonzero(mismatch)[0])
        failures.append(f"{int(mismatch.sum())} of {n} frames differ from the golden integer model (first: {first})")
    if not max_ang <= tolerance_deg:  # fail closed: a NaN angle is a failure, never a pass
        failures.append(f"max quaternion angle to the float model {max_ang:.3f} deg > tolerance {tolerance_deg} deg")
    stream = None
    if (smooth or getattr(model, "motion", None) is not None) and prepare is None and frames.trial is not None:
        from .verify_stream import stream_rate, verify_stream

        stream = verify_stream(client, im, frames.trial, stream_rate(frames.rate_hz), smooth=smooth)
        failures += stream["failures"]
    c = client.counters
    if c.timeouts:
        failures.append(f"{c.timeouts} request timeouts")
    unit = info.cycle_unit
    result = {
        "passed": not failures,
        "bit_exact": bit_exact,
        "mismatched_frames": int(mismatch.sum()),
        "frames": int(n),
        "skipped_invalid_frames": int(len(frames.world) - n),
        "max_quat_angle_deg": max_ang,
        "mean_quat_angle_deg": float(np.mean(ang)) if len(ang) else float("nan"),
        "joint_position_delta_cm": delta_cm,
        "tolerance_deg": float(tolerance_deg),
        "latency_ms": {"p50": _pct(rtt, 50), "p99": _pct(rtt, 99), "max": _pct(rtt, 100)},
        "ping_latency_ms": {"p50": _pct(ping_rtt, 50), "p99": _pct(ping_rtt, 99)},
        "throughput_hz": float(len(rtt) / elapsed) if elapsed > 0 else 0.0,
        "device_cycles": {
            "mean": float(np.mean(cycles)) if cycles else 0.0,
            "max": int(max(cycles)) if cycles else 0,
            "unit": unit,
        },
        "crc_errors": int(c.crc_errors),
        "timeouts": int(c.timeouts),
        "retries": int(c.retries),
        "device_errors": int(device_errors),
        "link": c.to_json(),
        "device": info.to_json(),
        "model_hash": model.content_hash,
        "source": frames.source,
        "url": client.url,
        "failures": failures,
    }
    if stream is not None:
        result["stream"] = stream
    return result


def write_junit(result: dict, path: str | Path, overwrite: bool = True) -> Path:
    from sparsepose.core.fileio import atomic_path

    cases = [
        ("model_signature", None),
        *(
            [("stream_bit_exact_vs_golden", None if r_stream["bit_exact"] else "; ".join(r_stream["failures"]))]
            if (r_stream := result.get("stream")) is not None
            else []
        ),
        (
            "bit_exact_vs_golden",
            None if result["bit_exact"] else f"{result['mismatched_frames']} of {result['frames']} frames differ",
        ),
        (
            "float_tolerance",
            None
            if result["max_quat_angle_deg"] <= result["tolerance_deg"]
            else f"max angle {result['max_quat_angle_deg']:.3f} deg > {result['tolerance_deg']} deg",
        ),
        (
            "link_health",
            None
            if result["timeouts"] == 0 and result["device_errors"] == 0
            else f"{result['timeouts']} timeouts, {result['device_errors']} device errors",
        ),
    ]
    failures = sum(1 for _, f in cases if f)
    suite = ET.Element("testsuite", name="sparsepose.verify", tests=str(len(cases)), failures=str(failures))
    for name, fail in cases:
        case = ET.SubElement(suite, "testcase", classname="sparsepose.verify", name=name)
        if fail:
            ET.SubElement(case, "failure", message=fail).text = fail
    ET.SubElement(suite, "system-out").text = json.dumps(result, indent=1)
    with atomic_path(path, overwrite=overwrite) as tmp:
        ET.ElementTree(suite).write(tmp, encoding="utf-8", xml_declaration=True)
    return Path(path)


def summary_text(r: dict) -> str:
    lines = [
        f"{'PASSED' if r['passed'] else 'FAILED'}: {r['frames']} frames from {r['source']}",
        f"  device {r['device']['build_target']} fw {r['device']['firmware_version']}, model {r['model_hash'][:16]}…",
        f"  bit-exact vs golden integer model: {'yes' if r['bit_exact'] else 'NO'} "
        f"({r['mismatched_frames']} frames differ)",
        f"  vs float model: max {r['max_quat_angle_deg']:.3f} deg, mean {r['mean_quat_angle_deg']:.3f} deg "
        f"(tolerance {r['tolerance_deg']} deg), joint position delta {r['joint_position_delta_cm']:.3f} cm",
        f"  INFER round trip p50 {r['latency_ms']['p50']:.3f} ms, p99 {r['latency_ms']['p99']:.3f} ms, "
        f"{r['throughput_hz']:.1f}/s; PING p50 {r['ping_latency_ms']['p50']:.3f} ms",
        f"  device cycles mean {r['device_cycles']['mean']:.0f} {r['device_cycles']['unit']}, "
        f"max {r['device_cycles']['max']}",
        f"  link: crc errors {r['crc_errors']}, retries {r['retries']}, timeouts {r['timeouts']}, "
        f"device errors {r['device_errors']}",
    ]
    if "stream" in r:
        st = r["stream"]
        motion, smoothed = st.get("motion", True), st.get("smoothed", False)
        stages = " (2 filters)" if st.get("smoother_stages", 1) == 2 else ""
        how = ([f"motion over {st['history_frames']} frames"] if motion else []) + (
            [f"smoothed{stages}"] if smoothed else []
        )
        against = "golden model" + (" + history" if motion else "") + (" + smoother" if smoothed else "")
        lines.append(
            f"  stream ({st['frames']} frames of one trial at {st['rate_hz']} Hz, {', '.join(how)}): bit-exact vs "
            f"{against}: {'yes' if st['bit_exact'] else 'NO'} "
            f"({st['mismatched_frames']} frames differ)"
        )
    lines += [f"  failure: {f}" for f in r["failures"]]
    return "\n".join(lines)
