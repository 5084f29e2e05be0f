"""One self-contained HTML page for a fit's folder or a fit-dataset run (``coin-warp report RUN_DIR``).

A fit's folder (``coin-warp fit --out``) holds result.npz, config.json, losses.png, maybe
metrics.json and an export with overlay.mp4; a fit-dataset run (``coin-warp fit-dataset
--out``) holds summary.json / summary.csv and one such folder per sequence. The page shows:

- the metrics table (metrics.json: init and result), or the dataset's summary table with
  the mean of every metric over the fitted sequences;
- every other table found under the run folder: pipe tables of Markdown files and JSON files
  that hold a list of flat records or a mapping of names to flat records (eval tables);
- the loss curves of each stage, from result.npz's history (matplotlib, log scale);
- the overlay video (``overlay.mp4`` anywhere under the fit's folder, ``coin-warp export
  --overlay``), re-encoded as VP8 WebM (what every browser plays; the mp4's MPEG-4 Part 2
  is not) and embedded, or beside the page when large;
- the top view: the fitted person's trail (and the initial one), the cameras' path and
  viewing directions, from result.npz;
- the config (config.json) and its provenance: each file the page was made from with its
  size, time and SHA-256, the coin-warp version and, in a source checkout, its git commit.

Pictures are embedded as base64 PNG, so the page is one file that can be mailed or archived
(an embedded video too, up to ``MAX_EMBEDDED_VIDEO_BYTES``). It is written to a temporary
name and renamed.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import html
import io
import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError

REPORT_FILE = "report.html"
VIDEO_BESIDE = "report_overlay.webm"  # where a video too large to embed goes, beside the page
MAX_EMBEDDED_VIDEO_BYTES = 20 * 2**20
_KNOWN_JSON = {"config.json", "metrics.json", "summary.json"}  # shown in their own sections
_SKIP_DIRS = {"checkpoints", "meshes", "__pycache__"}


def write_report(run_dir, out_path=None) -> Path:
    """Write the page for ``run_dir`` (see the module doc); returns its path.

    The page goes to ``out_path``, by default RUN_DIR/report.html.

    Raises:
        FileNotFoundError: ``run_dir`` does not exist.
        InputError: it is neither a fit's folder (result.npz) nor a fit-dataset run
            (summary.json), or a file in it cannot be read (named in the message).
    """
    run = Path(run_dir)
    if not run.exists():
        raise FileNotFoundError(f"run folder not found: {run}")
    if not run.is_dir():
        raise InputError(f"RUN_DIR: {run} is a file, expected a fit's folder or a fit-dataset run")
    out = Path(out_path) if out_path is not None else run / REPORT_FILE
    if out.exists() and out.is_dir():
        raise InputError(f"--out: {out} is a folder, expected the .html file to write")
    if (run / "summary.json").is_file():
        kind, body, sources = _dataset_page(run, out)
    elif (run / "result.npz").is_file():
        kind, body, sources = _fit_page(run, out, level=2)
    else:
        raise InputError(f"RUN_DIR: {run} holds neither result.npz (a fit) nor summary.json (a fit-dataset run)")
    tables, table_sources = _found_tables(run)
    body += tables
    sources += table_sources
    body += _provenance(run, sources)
    page = _PAGE.format(title=html.escape(f"coin-warp {kind}: {run.resolve().name}"), style=_STYLE, body=body,
                        made=html.escape(_now()))  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return out


# ---------------------------------------------------------------------------- pages
def _fit_page(folder: Path, out: Path, *, level: int) -> tuple[str, str, list[Path]]:
    from coin_warp.fit.fitter import FitResult

    result_path = folder / "result.npz"
    try:
        result = FitResult.load(result_path)
    except (KeyError, TypeError, ValueError, OSError, EOFError) as error:
        raise InputError(
            f"{result_path}: not a readable coin-warp fit result ({type(error).__name__}: {error})"
        ) from None
    sources = [result_path]
    h = f"h{level}"
    summary = (f"<p>{result.transl.shape[0]} frames; SLAM scale s = {float(result.scale):.4f}, "
               f"h0 = {float(result.h0):.3f} m.</p>")  # fmt: skip
    parts = [f"<{h}>Fit: {html.escape(folder.name)}</{h}>", summary]
    metrics_path = folder / "metrics.json"
    if metrics_path.is_file():
        metrics = _read_json(metrics_path)
        sources.append(metrics_path)
        parts.append(f"<{h}>Metrics</{h}>" + _metrics_table(metrics))
    else:
        parts.append(f"<{h}>Metrics</{h}><p>No metrics.json (the fit had no ground truth to compare with).</p>")
    parts.append(f"<{h}>Loss curves</{h}>" + _image(_loss_figure(result.history), "loss curves per stage"))
    parts.append(f"<{h}>Overlay video</{h}>" + _video_section(folder, out, sources))
    parts.append(f"<{h}>Top view</{h}>" + _image(_top_view_figure(result), "top view of the person and the cameras"))
    config_path = folder / "config.json"
    if config_path.is_file():
        sources.append(config_path)
        config = _read_json(config_path)
        parts.append(
            f"<{h}>Config</{h}><p class='note'>{html.escape(config_path.name)}, as the fit saved it "
            f"(resolved; see Provenance for when and which file)</p>"
            f"<pre class='config'>{html.escape(json.dumps(config, indent=2))}</pre>"
        )
    return "fit", "\n".join(parts), sources


def _dataset_page(run: Path, out: Path) -> tuple[str, str, list[Path]]:
    summary_path = run / "summary.json"
    rows = _read_json(summary_path)
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise InputError(f"{summary_path}: expected a list of per-sequence records (coin-warp fit-dataset's summary)")
    sources = [summary_path] + ([run / "summary.csv"] if (run / "summary.csv").is_file() else [])
    columns = list(dict.fromkeys(k for r in rows for k in r))
    fitted = [r for r in rows if r.get("status") in ("fitted", "done before")]
    numeric = [c for c in columns if c not in ("sequence", "observations", "status", "error")
               and any(isinstance(r.get(c), (int, float)) for r in fitted)]  # fmt: skip
    mean = {c: float(np.mean([r[c] for r in fitted if isinstance(r.get(c), (int, float))])) for c in numeric}
    table = [[r.get(c, "") for c in columns] for r in rows]
    if mean:  # the last row: each metric's mean over the fitted sequences
        table.append([mean.get(c, "mean of the fitted" if i == 0 else "") for i, c in enumerate(columns)])
    failed = sum(r.get("status") == "failed" for r in rows)
    parts = [
        f"<h2>Fit-dataset run: {len(rows)} sequences, {len(fitted)} fitted, {failed} failed</h2>",
        _table(columns, table),
    ]
    for row in rows:
        folder = run / str(row.get("sequence", ""))
        if (folder / "result.npz").is_file() and folder.resolve() != run.resolve():
            _, section, more = _fit_page(folder, out, level=3)
            parts.append(f"<section class='sequence'>{section}</section>")
            sources += more
    return "fit-dataset run", "\n".join(parts), sources


# ---------------------------------------------------------------------------- tables
def _metrics_table(metrics) -> str:
    if isinstance(metrics, dict) and metrics and all(isinstance(v, dict) for v in metrics.values()):
        stages = list(metrics)  # e.g. init, result
        names = list(dict.fromkeys(k for v in metrics.values() for k in v))
        return _table(["metric", *stages], [[n, *(metrics[s].get(n, "") for s in stages)] for n in names])
    if isinstance(metrics, dict):
        return _table(["metric", "value"], [[k, v] for k, v in metrics.items()])
    raise InputError(f"metrics.json: expected a mapping of metrics, got {type(metrics).__name__}")


def _table(columns, rows) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _cell(value) -> str:
    if isinstance(value, bool) or value is None:
        return html.escape(str(value))
    if isinstance(value, (int, np.integer)):
        return str(value)
    if isinstance(value, (float, np.floating)):
        return f"{value:.4g}" if np.isfinite(value) else html.escape(str(value))
    return html.escape(str(value))


def _found_tables(run: Path) -> tuple[str, list[Path]]:
    """Markdown pipe tables and JSON record tables anywhere under ``run`` (eval tables)."""
    sections, sources = [], []
    for path in sorted(_walk(run)):
        tables = []
        if path.suffix == ".md":
            tables = [
                _table(cols, rows) for cols, rows in markdown_tables(path.read_text(encoding="utf-8", errors="replace"))
            ]
        elif path.suffix == ".json" and path.name not in _KNOWN_JSON:
            try:
                records = json.loads(path.read_text(encoding="utf-8"))
            except (ValueError, UnicodeDecodeError):
                continue  # not every JSON file is a table; one that is not JSON is not ours to judge
            table = json_table(records)
            if table is not None:
                tables = [_table(*table)]
        if tables:
            sources.append(path)
            sections.append(f"<h3>{html.escape(path.relative_to(run).as_posix())}</h3>" + "".join(tables))
    return (("<h2>Tables found in the run</h2>" + "".join(sections)) if sections else ""), sources


def _walk(run: Path):
    for folder, dirs, files in os.walk(run):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d not in _SKIP_DIRS]
        for name in files:
            if not name.startswith(".") and name.endswith((".md", ".json")):
                yield Path(folder) / name


def markdown_tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """The pipe tables of a Markdown text: (header cells, rows of cells) each."""
    tables, lines = [], text.splitlines()
    i = 0
    while i + 1 < len(lines):
        head, rule = lines[i].strip(), lines[i + 1].strip()
        if head.startswith("|") and set(rule.replace("|", "").replace(":", "").replace(" ", "")) == {"-"}:
            columns = _pipe_cells(head)
            rows = []
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(_pipe_cells(lines[i].strip()))
                i += 1
            tables.append((columns, rows))
        else:
            i += 1
    return tables


def _pipe_cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def json_table(records):
    """(columns, rows) of a list of flat records or a mapping of names to flat records, else None."""

    def flat(r):
        return isinstance(r, dict) and r and all(not isinstance(v, (dict, list)) for v in r.values())

    if isinstance(records, list) and records and all(flat(r) for r in records):
        columns = list(dict.fromkeys(k for r in records for k in r))
        return columns, [[r.get(c, "") for c in columns] for r in records]
    if isinstance(records, dict) and records and all(flat(r) for r in records.values()):
        columns = list(dict.fromkeys(k for r in records.values() for k in r))
        return ["", *columns], [[name, *(r.get(c, "") for c in columns)] for name, r in records.items()]
    return None


# ---------------------------------------------------------------------------- figures
def _figure_png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def _image(png: bytes, alt: str) -> str:
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"


def _loss_figure(history: dict) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    stages = [(name, records) for name, records in history.items() if records]
    fig = Figure(figsize=(4.2 * max(1, len(stages)), 3.4), dpi=90)
    FigureCanvasAgg(fig)
    if not stages:
        fig.text(0.5, 0.5, "no steps recorded", ha="center")
        return _figure_png(fig)
    for i, (name, records) in enumerate(stages):
        ax = fig.add_subplot(1, len(stages), i + 1)
        for term in sorted({k for r in records for k in r}):
            steps = [s for s, r in enumerate(records) if term in r]
            values = [max(float(records[s][term]), 1e-12) for s in steps]
            ax.plot(steps, values, lw=2.0 if term == "total" else 1.0, label=term)
        ax.set(yscale="log", title=f"{name} ({len(records)} steps)", xlabel="step")
        if i == 0:
            ax.set_ylabel("weighted loss")
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return _figure_png(fig)


def _top_view_figure(result) -> bytes:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.2), dpi=90)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    pelvis = np.asarray(result.joints)[:, 0]
    if "joints" in result.init:
        start = np.asarray(result.init["joints"])[:, 0]
        ax.plot(start[:, 0], start[:, 2], color="0.6", ls="--", lw=1, label="person at the start of the fit")
    ax.plot(pelvis[:, 0], pelvis[:, 2], color="tab:blue", lw=2, label="person (pelvis), fitted")
    cams = np.asarray(result.cam_to_world)
    ax.plot(cams[:, 0, 3], cams[:, 2, 3], color="tab:red", lw=1.2, label="cameras, fitted")
    step = max(1, len(cams) // 12)
    ax.quiver(cams[::step, 0, 3], cams[::step, 2, 3], cams[::step, 0, 2], cams[::step, 2, 2], color="tab:red",
              width=0.003, scale=20)  # fmt: skip
    ax.set(aspect="equal", xlabel="x [m]", ylabel="z [m]", title="top view (world, Y up)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _figure_png(fig)


# ---------------------------------------------------------------------------- video
def _video_section(folder: Path, out: Path, sources: list[Path]) -> str:
    from coin_warp.export.overlay import OVERLAY_FILE

    found = sorted(
        p for p in folder.rglob(OVERLAY_FILE) if not any(part.startswith(".") for part in p.relative_to(folder).parts)
    )
    if not found:
        return ("<p>No overlay video: <code>coin-warp export RESULT --overlay --observations OBS.npz --out "
                f"{html.escape(str(folder))}/export</code> draws one.</p>")  # fmt: skip
    video = found[0]
    sources.append(video)
    webm = to_webm(video)
    label = html.escape(video.relative_to(folder).as_posix())
    if len(webm) <= MAX_EMBEDDED_VIDEO_BYTES:
        src = f"data:video/webm;base64,{base64.b64encode(webm).decode()}"
    else:  # too large to embed: beside the page, linked relative to it
        beside = out.parent / (f"{folder.name}_{VIDEO_BESIDE}" if folder != out.parent else VIDEO_BESIDE)
        with atomic_path(beside) as tmp:
            tmp.write_bytes(webm)
        src = html.escape(os.path.relpath(beside, out.parent))
    return (f"<video controls muted loop playsinline preload='auto' src='{src}'></video>"
            f"<p class='note'>{label} (the fitted body over the video, and the world view)</p>")  # fmt: skip


def to_webm(path: Path) -> bytes:
    """The video at ``path`` re-encoded as VP8 WebM by OpenCV (bytes)."""
    import cv2

    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"overlay video: OpenCV cannot read {path}")
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    with tempfile.TemporaryDirectory() as folder:
        target = os.path.join(folder, "video.webm")
        writer = None
        try:
            while True:
                ok, frame = capture.read()
                if not ok:
                    break
                if writer is None:
                    writer = cv2.VideoWriter(
                        target, cv2.VideoWriter_fourcc(*"VP80"), fps, (frame.shape[1], frame.shape[0])
                    )
                writer.write(frame)
        finally:
            capture.release()
            if writer is not None:
                writer.release()
        if writer is None:
            raise InputError(f"overlay video: {path} holds no readable frame")
        return Path(target).read_bytes()


# ---------------------------------------------------------------------------- provenance
def _provenance(run: Path, sources: list[Path]) -> str:
    import coin_warp

    rows = []
    for path in dict.fromkeys(sources):
        stat = path.stat()
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        when = _dt.datetime.fromtimestamp(stat.st_mtime, _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
        rows.append([os.path.relpath(path, run), f"{stat.st_size:,} bytes", when, digest])
    facts = [
        ["coin-warp version", coin_warp.__version__],
        ["source commit", _source_commit() or "(not a git checkout)"],
        ["run folder", str(run.resolve())],
    ]
    return ("<h2>Provenance</h2>" + _table(["what", "value"], facts)
            + "<p>Files this page was made from (SHA-256, first 16 hex digits):</p>"
            + _table(["file", "size", "modified", "sha256"], rows))  # fmt: skip


def _source_commit() -> str | None:
    """The git commit of the coin-warp source this runs from, if it is a checkout."""
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0 or not done.stdout.strip():
        return None
    status = ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"]
    dirty = subprocess.run(status, capture_output=True, text=True, timeout=5, check=False).stdout.strip()
    return done.stdout.strip() + (" (with uncommitted changes)" if dirty else "")


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as error:
        raise InputError(f"{path}: not readable JSON ({error})") from None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


_STYLE = """
* { box-sizing: border-box; }
body { font-family: system-ui, sans-serif; margin: 2em auto; padding: 0 1em; max-width: 1140px; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
thead { background: #f0f0f0; }
img { max-width: 100%; border: 1px solid #ddd; }
video { width: 100%; max-width: 1100px; border: 1px solid #ddd; background: #000; image-rendering: pixelated; }
pre.config { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
section.sequence { border-top: 2px solid #ddd; margin-top: 2em; }
.note { color: #666; font-size: 0.85em; }
"""

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>{style}</style>
</head>
<body>
<h1>{title}</h1>
<p class="note">Made by <code>coin-warp report</code> on {made}.</p>
{body}
</body>
</html>
"""
