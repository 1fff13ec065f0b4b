"""``sparsepose view`` in a real browser: headless Debian chromium driven by selenium.

Each test starts the real command (a subprocess) on the tiny toy recording of tests/link_fixtures.py
— alone, with host models, or streaming through the emulated host device — opens the page and
checks from the browser's side: no console errors, a 3-D canvas that is not blank and changes
while playing, the error plot and link figures, and that pausing stops the changes. Bad input (no
device at the URL, a device running another model, a port in use) must give a clear message in the
terminal and in the page, exit status 2 and no traceback. Skipped when chromium is not installed.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import link_fixtures as L
import numpy as np
import pytest

CHROMIUM, DRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--window-size=1280,800",
)

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (os.path.exists(CHROMIUM) and os.path.exists(DRIVER)),
        reason="needs Debian's chromium and chromium-driver (see .ci/setup)",
    ),
]


@pytest.fixture(scope="module")
def shared(tmp_path_factory) -> Path:
    return L.shared_folder(tmp_path_factory)


@pytest.fixture(scope="module")
def browser():
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in FLAGS:
        opts.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="sparsepose-chromium-")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    yield driver
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)


class View:
    """A running ``sparsepose view`` subprocess and its URL (first line of its stdout)."""

    def __init__(self, *args: str, timeout: float = 30.0) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sparsepose.cli", "view", *args, "--port", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline().strip()
        if not line.startswith("http://"):
            self.proc.kill()
            raise AssertionError(f"no URL from sparsepose view: {line!r} {self.proc.stderr.read()}")
        self.url = line

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=20)
        return self.proc.returncode, err


def _open(browser, url: str) -> None:
    browser.get_log("browser")  # drop messages of earlier pages
    browser.get(url)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if browser.execute_script("return document.body.innerText").find("sparsepose view —") >= 0:
            return
        time.sleep(0.2)
    raise AssertionError("the page never showed the view's title")


def _wait_text(browser, text: str, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    body = ""
    while time.monotonic() < deadline:
        body = browser.execute_script("return document.body.innerText")
        if text in body:
            return body
        time.sleep(0.2)
    raise AssertionError(f"{text!r} never appeared in the page; it shows:\n{body[-1500:]}")


def _scene(browser) -> np.ndarray:
    """The left 60 % of the 3-D canvas as an RGB array (the control panel floats on the right)."""
    import matplotlib.image as mpimg

    png = browser.get_screenshot_as_png()
    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3]
    r = browser.execute_script(
        "const c=[...document.querySelectorAll('canvas')].sort((a,b)=>b.width*b.height-a.width*a.height)[0];"
        "const r=c.getBoundingClientRect(); return [r.left, r.top, r.width, r.height, window.devicePixelRatio];"
    )
    x, y, w, h, dpr = r
    x0, y0 = int(x * dpr), int((y + 0.2 * h) * dpr)  # below the toast in the top-left corner
    return img[y0 : int((y + h) * dpr), x0 : x0 + int(0.6 * w * dpr)]


def _changed(a: np.ndarray, b: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(a - b).max(axis=-1) > 0.02))


def _console_errors(browser) -> list[str]:
    return [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]


def _click(browser, label: str) -> None:
    from selenium.webdriver.common.by import By

    browser.find_element(By.XPATH, f"//button[normalize-space()='{label}']").click()


def _check_playing_then_paused(browser) -> None:
    a = _scene(browser)
    background = a[0, 0]
    not_background = int(np.count_nonzero(np.abs(a - background).max(axis=-1) > 0.1))
    assert not_background > 2000, f"the 3-D view looks blank ({not_background} pixels differ from the background)"
    time.sleep(0.8)
    b = _scene(browser)
    assert _changed(a, b) > 200, "the skeletons did not move between two screenshots while playing"
    _click(browser, "Pause")
    _wait_text(browser, "paused")
    time.sleep(0.5)
    c = _scene(browser)
    time.sleep(0.8)
    d = _scene(browser)
    assert _changed(c, d) == 0, f"{_changed(c, d)} pixels changed while paused"


def test_recording_with_host_models(browser, shared):
    data, model = L.tiny_dataset(shared), L.tiny_model(shared, "mlp")
    view = View("--data", str(data), "--model", str(model))
    try:
        _open(browser, view.url)
        body = _wait_text(browser, "mean joint position error")
        assert "float (cm)" in body and "fake-quant (cm)" in body
        assert browser.execute_script("return document.querySelectorAll('.uplot canvas').length") >= 1
        _wait_text(browser, "dropped for view")
        _check_playing_then_paused(browser)
        errors = _console_errors(browser)
    finally:
        browser.get("about:blank")  # leave the page before its server goes (no reconnect errors later)
        rc, err = view.stop()
    assert errors == [], errors
    assert rc == 0 and "Traceback" not in err, err


@pytest.fixture(scope="module")
def device(shared):
    from sparsepose.host import emulator

    binary = L.built_device(L.tiny_model(shared, "mlp"), "host", shared)
    dev = emulator.start_device(binary, "host", "serial")
    yield dev
    dev.stop()


def test_device_stream_at_60hz(browser, shared, device):
    data, model = L.tiny_dataset(shared), L.tiny_model(shared, "mlp")
    view = View("--data", str(data), "--model", str(model), "--device", device.url, "--rate", "60")
    try:
        _open(browser, view.url)
        body = _wait_text(browser, "device link")
        for figure in ("rate", "latency p50", "late", "lost", "CRC errors", "dropped for view", "device (cm)"):
            assert figure in body, figure
        _wait_text(browser, "device (last pass): received 80")  # one whole pass of the 80-frame trial
        _check_playing_then_paused(browser)
        errors = _console_errors(browser)
    finally:
        browser.get("about:blank")  # leave the page before its server goes (no reconnect errors later)
        rc, err = view.stop()
    assert errors == [], errors
    assert rc == 0 and "Traceback" not in err, err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_no_device_at_the_url(browser, shared):
    data = L.tiny_dataset(shared)
    view = View(
        "--data", str(data), "--device", f"socket://127.0.0.1:{_free_port()}", "--timeout", "0.3", "--retries", "0"
    )
    try:
        _open(browser, view.url)
        body = _wait_text(browser, "error:")
        errors = _console_errors(browser)
    finally:
        browser.get("about:blank")  # leave the page before its server goes (no reconnect errors later)
        rc, err = view.stop()
    assert "127.0.0.1" in body.split("error:", 1)[1][:300]
    assert rc == 2 and "error: " in err and "Traceback" not in err, err
    assert errors == [], errors


def test_model_that_does_not_match_the_device(browser, shared, device):
    data, other = L.tiny_dataset(shared), L.tiny_model(shared, "nns")
    view = View("--data", str(data), "--model", str(other), "--device", device.url)
    try:
        _open(browser, view.url)
        body = _wait_text(browser, "runs another model")
    finally:
        browser.get("about:blank")
        rc, err = view.stop()
    assert "model hash" in body and "kind: device mlp, file nns" in body
    assert rc == 2 and "error: the device at" in err and "Traceback" not in err, err


def test_port_in_use(shared):
    data = L.tiny_dataset(shared)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = subprocess.run(
            [sys.executable, "-m", "sparsepose.cli", "view", "--data", str(data), "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert res.returncode == 2, res.stderr
    assert f"error: port {port} on 127.0.0.1 is already in use" in res.stderr
    assert "Traceback" not in res.stderr


# ---------------------------------------------------------------------------------- stream --view
#: frames of the one trial streamed with --view: at 60 Hz long enough (12 s) for the page to load and
#: two screenshots to be taken while the stream runs
STREAM_FRAMES = 720


def _long_trial(shared: Path) -> Path:
    from sparsepose.core import toy
    from sparsepose.core.dataset import save

    path = shared / "toy-stream.spd"
    if not path.exists():
        save(toy.generate(subjects=1, frames_per_subject=2 * STREAM_FRAMES, rate=60.0, seed=5), path)
    return path


def _stream_cmd(url: str, data: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "sparsepose.cli",
        "stream",
        url,
        "--data",
        str(data),
        "--rate",
        "60",
        "--json",
        "--out",
        str(out),
        *extra,
    ]


def _view_url(proc: subprocess.Popen) -> str:
    """The page's address from the ``view: URL ...`` line ``stream --view`` prints on stderr."""
    assert proc.stderr is not None
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("view: http://"):
            return line.split()[1]
    raise AssertionError(f"no view URL from sparsepose stream --view: {''.join(seen)}")


def test_stream_view(browser, shared, device):
    from sparsepose.host import emulator

    data, model = _long_trial(shared), L.tiny_model(shared, "mlp")
    plain_dev = emulator.start_device(L.built_device(model, "host", shared), "host", "serial")
    plain_out, view_out = shared / "stream-plain.npz", shared / "stream-view.npz"
    try:  # the same stream without the view, at the same time on a second device of the same build
        plain = subprocess.Popen(
            _stream_cmd(plain_dev.url, data, plain_out, "--force"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        viewed = subprocess.Popen(
            _stream_cmd(device.url, data, view_out, "--force", "--view", "--port", "0", "--model", str(model)),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            t0 = time.monotonic()
            _open(browser, _view_url(viewed))
            t1 = time.monotonic()
            _wait_text(browser, "streaming to")
            a = _scene(browser)
            t2 = time.monotonic()
            body = browser.execute_script("return document.body.innerText")
            assert "streaming to" in body, (
                f"the stream ended before the first screenshot (page {t1 - t0:.1f} s, "
                f"screenshot {t2 - t1:.1f} s); make STREAM_FRAMES larger"
            )
            background = a[0, 0]
            assert int(np.count_nonzero(np.abs(a - background).max(axis=-1) > 0.1)) > 2000, "blank 3-D view"
            time.sleep(0.5)
            b = _scene(browser)  # the stream may just have ended: then b shows its last frame
            assert _changed(a, b) > 200, "the skeletons did not move between two screenshots while streaming"
            rate = re.search(r"rate ([0-9.]+) Hz \(target 60 Hz\)", body)
            assert rate and 40.0 < float(rate.group(1)) < 80.0, body  # the stream's answered rate, not the view's
            for figure in ("latency p50", "dropped for view", "device (cm)", "float (cm)"):
                assert figure in body, figure
            body = _wait_text(browser, "stream finished", timeout=30)
            assert f"sent {STREAM_FRAMES}, answered {STREAM_FRAMES}" in body, body
            errors = _console_errors(browser)
        finally:
            browser.get("about:blank")
            viewed.send_signal(signal.SIGTERM)
            v_out, v_err = viewed.communicate(timeout=30)
            p_out, p_err = plain.communicate(timeout=30)
    finally:
        plain_dev.stop()
    assert errors == [], errors
    assert viewed.returncode == 0 and "Traceback" not in v_err, v_err
    assert plain.returncode == 0, p_err
    import json

    with_view, without = json.loads(v_out), json.loads(p_out)
    for key in ("sent", "answered", "lost", "restarts", "device_errors"):
        assert with_view[key] == without[key], (key, with_view, without)
    assert with_view["answered"] == STREAM_FRAMES and with_view["device_stats"]["dropped"] == 0
    a_npz, b_npz = np.load(view_out), np.load(plain_out)
    assert np.array_equal(a_npz["poses"], b_npz["poses"], equal_nan=True)
    assert np.array_equal(a_npz["reference"], b_npz["reference"])


def test_stream_view_port_in_use(shared, device):
    data = L.tiny_dataset(shared)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = subprocess.run(
            _stream_cmd(device.url, data, shared / "unused.npz", "--view", "--port", str(port)),
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert res.returncode == 2, res.stderr
    assert f"error: port {port} on 127.0.0.1 is already in use" in res.stderr
    assert "streaming trial" not in res.stderr and res.stdout == "", "the stream started before the port check"
    assert not (shared / "unused.npz").exists() and "Traceback" not in res.stderr
    res = subprocess.run(
        _stream_cmd(device.url, data, shared / "unused.npz", "--model", "m.spz"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "error: --model is shown beside the device by the view" in res.stderr


# ---------------------------------------------------------------------------------- view --live
class LiveView(View):
    """``sparsepose view --live``: the page's URL, then the tap's client URL, on stdout."""

    def __init__(self, *args: str) -> None:
        super().__init__("--live", *args)
        assert self.proc.stdout is not None
        self.client_url = self.proc.stdout.readline().strip()
        assert self.client_url, self.proc.stderr.read() if self.proc.stderr else ""


#: frames of the trial streamed through the tap at 60 Hz (24 s): the page, two screenshots and the
#: figures fit while it runs even when the shared machine is loaded
LIVE_FRAMES = 1440


def _live_trial(shared: Path) -> Path:
    from sparsepose.core import toy
    from sparsepose.core.dataset import save

    path = shared / "toy-live.spd"
    if not path.exists():
        save(toy.generate(subjects=1, frames_per_subject=2 * LIVE_FRAMES, rate=60.0, seed=6), path)
    return path


def test_live_tap_shows_another_clients_stream_and_changes_nothing(browser, shared, device):
    """A stream through the tap, watched in chromium, then the same stream straight to a second device.

    The view runs at ``--max-fps 15`` (the browser's load on the shared cores; the link does not care),
    the page is left while the rest of the stream runs, and the direct stream runs after the tapped
    one, not beside it, for the same reason: this checks what the tap forwards and shows, not how a
    loaded 2-core machine schedules (the latency test below measures that).
    """
    from sparsepose.host import emulator

    data, model = _live_trial(shared), L.tiny_model(shared, "mlp")
    plain_dev = emulator.start_device(L.built_device(model, "host", shared), "host", "serial")
    plain_out, tapped_out = shared / "live-plain.npz", shared / "live-tapped.npz"
    live = LiveView("--device", device.url, "--model", str(model), "--max-fps", "15")
    browser.set_window_size(960, 600)  # a quarter fewer pixels for the software renderer
    try:
        _open(browser, live.url)
        _wait_text(browser, "tapped link")
        tapped = subprocess.Popen(
            _stream_cmd(live.client_url, data, tapped_out, "--force"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            body = _wait_text(browser, "inferences passing", timeout=30)
            a = _scene(browser)
            background = a[0, 0]
            assert int(np.count_nonzero(np.abs(a - background).max(axis=-1) > 0.1)) > 2000, "blank 3-D view"
            time.sleep(0.5)
            b = _scene(browser)
            body = browser.execute_script("return document.body.innerText")
            if tapped.poll() is not None:
                raise AssertionError(f"the stream through the tap ended early: {tapped.communicate()}")
            assert _changed(a, b) > 200, "the skeletons did not move between two screenshots while the stream ran"
            rate = re.search(r"rate ([0-9.]+) Hz answered", body)
            assert rate and 40.0 < float(rate.group(1)) < 80.0, body  # the client's 60 Hz, seen at the tap
            for figure in ("latency request→reply at the tap p50", "CRC errors 0", "dropped for view", "STREAM_FRAME"):
                assert figure in body, figure
            assert "device vs float model" in body and "device (cm)" in body
            # Leave the page while the rest of the stream runs: a software-rendering chromium takes
            # both shared cores from the stream's client and the devices (docs/view.md has the
            # figures with the browser watching throughout), and come back when the stream is done.
            browser.get("about:blank")
            t_out, t_err = tapped.communicate(timeout=60)
            _open(browser, live.url)
            body = _wait_text(browser, f"STREAM_FRAME {LIVE_FRAMES}", timeout=20)
            assert f"STREAM_POSE {LIVE_FRAMES}" in body and f"{LIVE_FRAMES} in all" in body, body
            # The page just reopened draws the scene it is sent; once that has settled (two equal
            # screenshots), nothing may move any more: no poses come after the stream.
            deadline = time.monotonic() + 15
            c = _scene(browser)
            while True:
                time.sleep(0.5)
                d = _scene(browser)
                if _changed(c, d) == 0 or time.monotonic() > deadline:
                    break
                c = d
            assert _changed(c, d) == 0, f"the reopened page never settled ({_changed(c, d)} pixels changed)"
            time.sleep(1.0)
            e = _scene(browser)
            assert _changed(d, e) == 0, f"{_changed(d, e)} pixels changed after the stream ended"
            errors = _console_errors(browser)
        finally:
            if tapped.poll() is None:
                tapped.kill()
                tapped.communicate()
        browser.get("about:blank")
        plain = subprocess.run(
            _stream_cmd(plain_dev.url, data, plain_out, "--force"), capture_output=True, text=True, timeout=120
        )
    finally:
        browser.get("about:blank")
        browser.set_window_size(1280, 800)
        rc, err = live.stop()
        plain_dev.stop()
    assert errors == [], errors
    assert rc == 0 and "Traceback" not in err, err
    assert f"answered {LIVE_FRAMES};" in err and "undecodable to device 0, to client 0" in err, err
    assert tapped.returncode in (0, 1) and plain.returncode in (0, 1), (t_err, plain.stderr)
    import json

    through, direct = json.loads(t_out), json.loads(plain.stdout)
    print(f"\nthrough the tap: {_stream_line(through)}\ndirect, after it: {_stream_line(direct)}")
    # Nothing lost on the way: every reply reached the client, in time (answered) or after the stream's
    # 1 s reply timeout (stale: a loaded 2-core machine with a browser open can delay a reply that
    # long, through the tap or not), with no damaged or undecodable frame.
    for r in (through, direct):
        assert r["sent"] == LIVE_FRAMES and r["answered"] + r["link"]["stale_replies"] == LIVE_FRAMES, r
        assert r["restarts"] == r["device_errors"] == 0 and r["device_stats"]["dropped"] == 0, r
        assert r["link"]["crc_errors"] == r["link"]["decode_errors"] == 0, r
    a_npz, b_npz = np.load(tapped_out), np.load(plain_out)
    both = np.isfinite(a_npz["poses"]).all(axis=(1, 2)) & np.isfinite(b_npz["poses"]).all(axis=(1, 2))
    assert both.sum() >= through["answered"] + direct["answered"] - LIVE_FRAMES
    assert np.array_equal(a_npz["poses"][both], b_npz["poses"][both])  # every pose bit-exact
    if through["lost"] == direct["lost"] == 0:
        assert np.array_equal(a_npz["poses"], b_npz["poses"])


def _stream_line(r: dict) -> str:
    return (
        f"sent {r['sent']}, answered {r['answered']}, late {r['late']}, lost {r['lost']} "
        f"(stale replies {r['link']['stale_replies']}), latency p50 {r['latency_ms_p50']:.1f} ms, "
        f"p99 {r['latency_ms_p99']:.1f} ms"
    )


def _percentiles(ms: list[float]) -> tuple[float, float]:
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99))


def test_live_tap_added_latency(browser, shared, device):
    """INFER round trips through the tap vs straight to a second device of the same build, interleaved.

    Printed (``-s``) for docs/view.md: without and then with chromium watching the page.
    """
    from sparsepose.core.dataset import load
    from sparsepose.host import emulator
    from sparsepose.host.client import DeviceClient
    from sparsepose.host.transports import open_url
    from sparsepose.host.view.producer import sensor_inputs

    model = L.tiny_model(shared, "mlp")
    ds = load(_long_trial(shared))
    plain_dev = emulator.start_device(L.built_device(model, "host", shared), "host", "serial")
    live = LiveView("--device", device.url)
    direct = through = None
    rows = {}
    try:
        direct = DeviceClient(open_url(plain_dev.url), timeout=2.0, retries=0)
        through = DeviceClient(open_url(live.client_url), timeout=2.0, retries=0)
        sensors = sensor_inputs(np.asarray(ds.quat[:LATENCY_INFERS]), direct.hello())
        assert through.hello().model_hash == direct.hello().model_hash
        for phase in ("no browser", "chromium watching"):
            if phase == "chromium watching":
                _open(browser, live.url)
                _wait_text(browser, "tapped link")
            ms: dict[str, list[float]] = {"direct": [], "tap": []}
            for q in sensors:
                for name, client in (("direct", direct), ("tap", through)):
                    t0 = time.perf_counter()
                    pose = client.infer(q)
                    ms[name].append((time.perf_counter() - t0) * 1e3)
                    if name == "direct":
                        expected = pose.pose
                    else:
                        assert np.array_equal(pose.pose, expected)  # the tap changes no bit
            rows[phase] = {k: _percentiles(v) for k, v in ms.items()}
    finally:
        for c in (direct, through):
            if c is not None:
                c.close()
        browser.get("about:blank")
        rc, err = live.stop()
        plain_dev.stop()
    assert rc == 0 and "Traceback" not in err, err
    assert f"INFER {2 * LATENCY_INFERS}" in err, err
    for phase, r in rows.items():
        print(
            f"\n{phase}: INFER p50/p99 direct {r['direct'][0]:.3f}/{r['direct'][1]:.3f} ms, "
            f"through the tap {r['tap'][0]:.3f}/{r['tap'][1]:.3f} ms ({LATENCY_INFERS} each, interleaved)"
        )
    added_p50 = rows["no browser"]["tap"][0] - rows["no browser"]["direct"][0]
    # Two more pty hops and one more process to wake per direction: a few ms on a loaded 2-core
    # machine; a tap that polled, or waited on the view, would add a frame period or more.
    assert added_p50 < 5.0, rows


#: INFER round trips per client and phase in the latency test
LATENCY_INFERS = 400


def test_live_bad_input(shared, device):
    data_less = ["--port", "0"]
    runs = []
    free = _free_port()
    runs.append(
        (
            ["--device", f"socket://127.0.0.1:{free}", "--timeout", "0.3", "--retries", "0"],
            f"127.0.0.1:{free}",
        )
    )
    runs.append((["--device", device.url, "--model", str(L.tiny_model(shared, "nns"))], "runs another model"))
    runs.append((["--device", "inproc:///x.spz"], "cannot tap inproc:///x.spz"))
    runs.append((["--device", device.url, "--data", str(L.tiny_dataset(shared))], "--data is for a recording"))
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        runs.append(
            (
                ["--device", device.url, "--listen", f"socket://127.0.0.1:{port}"],
                f"port {port} on 127.0.0.1 is already in use",
            )
        )
        for args, message in runs:
            res = subprocess.run(
                [sys.executable, "-m", "sparsepose.cli", "view", "--live", *args, *data_less],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert res.returncode == 2, (args, res.stderr)
            assert "error: " in res.stderr and message in res.stderr, (args, res.stderr)
            assert "Traceback" not in res.stderr and res.stdout == "", (args, res.stderr, res.stdout)


def test_live_tap_on_slcan(shared):
    """The tap on an SLCAN line: ISO-TP and raw-CAN streams pass unchanged and are decoded (no browser)."""
    import json

    from sparsepose.host import emulator

    data, model = L.tiny_dataset(shared), L.tiny_model(shared, "mlp")
    can_dev = emulator.start_device(L.built_device(model, "host", shared), "host", "can")
    try:
        live = LiveView("--device", can_dev.url)
        try:
            assert live.client_url.startswith("can://slcan//dev/pts/"), live.client_url
            reports = []
            for extra in ((), ("--raw",)):
                res = subprocess.run(
                    _stream_cmd(live.client_url, data, shared / "slcan.npz", "--force", *extra),
                    capture_output=True,
                    text=True,
                    timeout=120,
                )
                assert res.returncode == 0, res.stderr
                reports.append(json.loads(res.stdout))
        finally:
            rc, err = live.stop()
    finally:
        can_dev.stop()
    n = reports[0]["sent"]
    assert all(r["answered"] == r["sent"] == n and r["lost"] == 0 for r in reports), reports
    assert rc == 0 and "Traceback" not in err, err
    assert f"STREAM_FRAME {n}" in err and f"raw CAN sensor set {n}" in err and f"raw CAN pose {n}" in err, err
    assert f"answered {2 * n};" in err and "undecodable to device 0, to client 0" in err, err
