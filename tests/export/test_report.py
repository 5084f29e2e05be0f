"""``coin-warp report RUN_DIR``: the page's content (every machine), and the page in a real browser.

Headless Chromium over the DevTools protocol: no console errors, the video plays; skipped where
Chromium is absent.
"""

import base64
import fcntl
import hashlib
import json
import os
import queue
import re
import shutil
import subprocess
import threading

import pytest
from export_helpers import result_from_truth

from coin_warp.cli import main
from coin_warp.data.synth.simulate import GroundTruth
from coin_warp.export.report import json_table, markdown_tables, write_report
from coin_warp.validate import InputError

W, H, T = 96, 64, 8


@pytest.fixture(scope="module")
def fit_dir(tmp_path_factory):
    """A fit's folder as `coin-warp fit` + `export --overlay` leave it (the 'fit' is the ground truth)."""
    from coin_warp.data.synth.world import SequenceSpec, write_sequence
    from coin_warp.export.overlay import render_overlay

    root = tmp_path_factory.mktemp("report")
    spec = SequenceSpec(seed=5, motion="walk", camera="orbiting", num_frames=T, num_points=300, image_size=(W, H))
    write_sequence(root / "seq", spec, picture=False, video=True)
    truth = GroundTruth.load(root / "seq" / "ground_truth.npz")
    history = {
        f"stage{s}": [{"total": 10.0 / (1 + i + 3 * s), "l2d": 5.0 / (1 + i), "smooth": 0.1} for i in range(6)]
        for s in (1, 2, 3)
    }
    result = result_from_truth(truth, history, init_offset=(0.3, 0.0, 0.0))
    run = root / "fit"
    run.mkdir()
    result.save(run / "result.npz")
    (run / "metrics.json").write_text(json.dumps({"init": {"wa_mpjpe": 0.41, "scale_error": 0.3},
                                                  "result": {"wa_mpjpe": 0.0871, "scale_error": 0.02}}))  # fmt: skip
    (run / "config.json").write_text(json.dumps({"steps": [6, 6, 6], "device": "cpu", "seed": 0}))
    (run / "eval").mkdir()
    (run / "eval" / "table.md").write_text(
        "# eval\n\n| method | WA-MPJPE |\n|---|---:|\n| init | 0.41 |\n| COIN | 0.087 |\n"
    )
    render_overlay(run / "result.npz", root / "seq" / "observations.npz", run / "export")
    return run


def test_fit_page_content(fit_dir, tmp_path):
    out = write_report(fit_dir, tmp_path / "page.html")
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>")
    assert "<td>wa_mpjpe</td><td>0.41</td><td>0.0871</td>" in page  # metrics: init, result
    assert "<td>COIN</td><td>0.087</td>" in page and "eval/table.md" in page  # the eval table found below the run
    assert page.count("data:image/png;base64,") == 2  # loss curves, top view
    video = re.search(r"<video [^>]*src='data:video/webm;base64,([^']+)'", page)
    assert video is not None
    webm = base64.b64decode(video.group(1))
    assert webm[:4] == b"\x1a\x45\xdf\xa3"  # an EBML (WebM) file
    assert "&quot;steps&quot;: [\n    6," in page  # the config, escaped
    digest = hashlib.sha256((fit_dir / "result.npz").read_bytes()).hexdigest()[:16]
    assert "<td>result.npz</td>" in page and digest in page  # provenance
    assert "src='http" not in page and "href='http" not in page  # self-contained: nothing fetched


def test_dataset_page_and_the_command(fit_dir, tmp_path, capsys):
    run = tmp_path / "dataset"
    run.mkdir()
    shutil.copytree(fit_dir, run / "walk")
    rows = [
        {"sequence": "walk", "observations": "x/obs.npz", "status": "fitted", "wa_mpjpe": 0.1, "seconds": 3.0},
        {"sequence": "jump", "observations": "y/obs.npz", "status": "fitted", "wa_mpjpe": 0.3, "seconds": 5.0},
        {"sequence": "bad", "observations": "z/obs.npz", "status": "failed", "error": "InputError: no"},
    ]
    (run / "summary.json").write_text(json.dumps(rows))
    assert main(["report", str(run)]) == 0
    assert f"wrote {run / 'report.html'}" in capsys.readouterr().out
    page = (run / "report.html").read_text()
    assert "3 sequences, 2 fitted, 1 failed" in page
    assert "<td>mean of the fitted</td>" in page and "<td>0.2</td><td>4</td>" in page  # means of wa_mpjpe, seconds
    assert "Fit: walk" in page and "data:video/webm" in page  # the sequence's own section
    assert not list(run.glob(".*tmp*"))


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="run folder not found"):
        write_report(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="neither result.npz"):
        write_report(tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text("{not json")
    with pytest.raises(InputError, match="summary.json: not readable JSON"):
        write_report(tmp_path / "bad")
    assert not (tmp_path / "bad" / "report.html").exists()


def test_table_readers():
    text = "intro\n\n| a | b |\n|:--|--:|\n| 1 | 2 |\n| 3 | 4 |\n\nnot | a table\n"
    assert markdown_tables(text) == [(["a", "b"], [["1", "2"], ["3", "4"]])]
    assert json_table([{"x": 1}, {"x": 2, "y": "z"}]) == (["x", "y"], [[1, ""], [2, "z"]])
    assert json_table({"walk": {"err": 0.1}}) == (["", "err"], [["walk", 0.1]])
    assert json_table({"nested": {"a": [1, 2]}}) is None and json_table([1, 2]) is None


# ---------------------------------------------------------------------------- in a browser
def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


class DevTools:
    """Chromium driven over --remote-debugging-pipe (fd 3 in, fd 4 out; NUL-separated JSON)."""

    def __init__(self, binary: str, profile: str) -> None:
        to_browser, self._write = os.pipe()
        self._read, from_browser = os.pipe()
        # keep our ends and theirs clear of 3 and 4, where the browser expects its pipe
        to_browser, from_browser = (fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_browser, from_browser))

        def plumbing():
            os.dup2(to_browser, 3)
            os.dup2(from_browser, 4)

        self.process = subprocess.Popen(
            [binary, "--headless=new", "--no-sandbox", "--disable-gpu", "--remote-debugging-pipe", "--no-first-run",
             "--mute-audio", "--autoplay-policy=no-user-gesture-required", f"--user-data-dir={profile}",
             "--window-size=1200,1800", "about:blank"],
            preexec_fn=plumbing, close_fds=False,  # noqa: PLW1509 (the child only calls dup2) stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(to_browser)
        os.close(from_browser)
        self._next_id = 0
        self.events: list[dict] = []
        self._replies: queue.Queue = queue.Queue()
        threading.Thread(target=self._listen, daemon=True).start()

    def _listen(self) -> None:
        buffer = b""
        while True:
            chunk = os.read(self._read, 1 << 16)
            if not chunk:
                return
            buffer += chunk
            while b"\0" in buffer:
                raw, buffer = buffer.split(b"\0", 1)
                message = json.loads(raw)
                (self._replies.put(message) if "id" in message else self.events.append(message))

    def call(self, method: str, session: str | None = None, timeout: float = 60.0, **params):
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._write, json.dumps(message).encode() + b"\0")
        while True:
            reply = self._replies.get(timeout=timeout)
            if reply["id"] == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def wait_for(self, method: str, timeout: float = 60.0) -> None:
        import time

        end = time.monotonic() + timeout
        while not any(e.get("method") == method for e in self.events):
            if time.monotonic() > end:
                raise TimeoutError(method)
            time.sleep(0.05)

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (RuntimeError, queue.Empty, OSError):
            self.process.terminate()  # it did not answer: stop it
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
        os.close(self._write)


PLAY = """(async () => {
  const v = document.querySelector('video');
  if (!v) return {found: false};
  v.muted = true;
  if (v.readyState < 3) {
    await new Promise((ok, fail) => {
      v.addEventListener('canplay', ok, {once: true});
      v.addEventListener('error', () => fail(new Error('video error ' + (v.error && v.error.code))), {once: true});
      setTimeout(() => fail(new Error('no canplay; readyState ' + v.readyState)), 20000);
    });
  }
  await v.play();
  const start = v.currentTime;
  await new Promise(r => setTimeout(r, 150));
  return {found: true, readyState: v.readyState, advanced: v.currentTime - start, paused: v.paused,
          duration: v.duration, width: v.videoWidth, height: v.videoHeight, error: v.error && v.error.code};
})()"""


@pytest.mark.skipif(_chromium() is None, reason="no chromium (apt-get install chromium)")
def test_page_in_headless_chromium(fit_dir, tmp_path):
    page = write_report(fit_dir, tmp_path / "report.html")
    browser = DevTools(_chromium(), str(tmp_path / "profile"))
    try:
        target = browser.call("Target.createTarget", url="about:blank")["targetId"]
        session = browser.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime.enable", "Log.enable", "Page.enable"):
            browser.call(domain, session)
        browser.call(
            "Emulation.setDeviceMetricsOverride", session, width=1100, height=1600, deviceScaleFactor=1, mobile=False
        )
        browser.call("Page.navigate", session, url=page.resolve().as_uri())
        browser.wait_for("Page.loadEventFired")
        state = browser.call("Runtime.evaluate", session, expression=PLAY, awaitPromise=True, returnByValue=True)
        shot = browser.call("Page.captureScreenshot", session, format="png", captureBeyondViewport=True)
    finally:
        browser.close()
    screenshot = tmp_path / "report.png"
    screenshot.write_bytes(base64.b64decode(shot["data"]))
    assert screenshot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and screenshot.stat().st_size > 20000
    errors = [e["params"] for e in browser.events
              if e.get("method") == "Runtime.exceptionThrown"
              or (e.get("method") == "Runtime.consoleAPICalled" and e["params"].get("type") == "error")
              or (e.get("method") == "Log.entryAdded" and e["params"]["entry"].get("level") == "error")]  # fmt: skip
    assert errors == []
    assert "exceptionDetails" not in state, state
    video = state["result"]["value"]
    assert video["found"] and video["error"] is None
    assert video["readyState"] >= 3 and not video["paused"] and video["advanced"] > 0  # it plays
    assert (video["width"], video["height"]) == (2 * W, H)
    assert abs(video["duration"] - T / 30.0) < 0.1
