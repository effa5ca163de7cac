"""The runner at scale and its outputs: executors (serial, local pool, Ray), resume after an interruption,
paper tables, plots, the HTML report, the summary schema, and torch.distributed feature statistics."""

from __future__ import annotations

import json
import re
import subprocess
from html.parser import HTMLParser
from importlib import resources

import numpy as np
import pytest

from vatools.errors import RunDirectoryError
from vatools.registry import models
from vatools.results import read_run
from vatools.runner import evaluate, score
from vatools.synthetic.loader import SyntheticLoader

SYN = {"scenes": 6, "seed": 3}


def _comparable(result):
    """The parts of a run that must not depend on how it was computed."""
    return result.summary["metrics"], result.per_sample


@pytest.fixture(scope="module")
def serial_run(synthetic_samples):
    return evaluate("constant_velocity", "synthetic", dataset_options=SYN, consistency=False)


def test_local_pool_gives_identical_numbers(serial_run):
    pooled = evaluate("constant_velocity", "synthetic", dataset_options=SYN, consistency=False, executor="local",
                      workers=2)
    assert "pdms" in serial_run.summary["metrics"]
    assert _comparable(pooled) == _comparable(serial_run)      # exact: the shard sums are exact


def test_ray_two_worker_cluster_gives_identical_numbers(serial_run):
    pytest.importorskip("ray", reason="ray (the optional ray extra) is not installed")
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = evaluate("constant_velocity", "synthetic", dataset_options=SYN, consistency=False, executor="ray")
    finally:
        ray.shutdown()
    assert _comparable(on_ray) == _comparable(serial_run)


def test_consistency_shards_on_a_pool_give_identical_numbers(synthetic_samples):
    kw = dict(dataset_options=SYN, mode="joint", consistency_max_samples=6, video_quality=False, pdms=None)
    serial = evaluate("ground_truth", "synthetic", **kw)
    pooled = evaluate("ground_truth", "synthetic", executor="local", workers=2, **kw)
    assert serial.summary["metrics"]["consistency_sim2"]["n"] == 6
    assert _comparable(pooled) == _comparable(serial)


def test_sharding_does_not_change_planning_sums(synthetic_samples):
    from vatools.families import ScoringContext
    from vatools.families.planning import PlanningFamily

    preds = {p.token: p for p in models.get("constant_velocity")().predict(synthetic_samples)}
    family = PlanningFamily()
    context = ScoringContext(loader=None)
    family.prepare(context)
    whole = family.merge([family.shard(context, synthetic_samples, preds)]).metrics
    # uneven shards merged in reverse order: a float running sum would differ in the last bits
    cuts = [0, 5, 17, 40, len(synthetic_samples)]
    parts = [family.shard(context, synthetic_samples[a:b], preds) for a, b in zip(cuts, cuts[1:], strict=False)][::-1]
    merged = family.merge(parts).metrics
    assert merged == whole


class FlakyModel:
    """Constant velocity that dies on its third batch the first time it runs (a killed job)."""

    name = "flaky_cv"
    modes = ("trajectory",)
    calls = 0
    fail = True

    def predict(self, samples, mode="trajectory"):
        FlakyModel.calls += 1
        if FlakyModel.fail and FlakyModel.calls == 3:
            raise KeyboardInterrupt("killed")
        return models.get("constant_velocity")().predict(samples, mode=mode)


def test_kill_and_resume_gives_the_uninterrupted_summary(tmp_path):
    models.register("flaky_cv", FlakyModel)
    try:
        out = tmp_path / "run"
        with pytest.raises(KeyboardInterrupt):
            evaluate("flaky_cv", "synthetic", dataset_options=SYN, out=out, batch_size=16, consistency=False)
        assert not (out / "summary.json").exists() and len(list((out / ".partial").glob("*.parquet"))) == 2
        # another configuration must not reuse the shards
        with pytest.raises(RunDirectoryError, match="another configuration"):
            evaluate("flaky_cv", "synthetic", dataset_options=SYN, out=out, batch_size=8, consistency=False)
        FlakyModel.fail = False
        resumed = evaluate("flaky_cv", "synthetic", dataset_options=SYN, out=out, batch_size=16, consistency=False)
        assert resumed.summary["timing"]["resumed_batches"] == 2 and not (out / ".partial").exists()
        fresh = evaluate("flaky_cv", "synthetic", dataset_options=SYN, out=tmp_path / "fresh", batch_size=16,
                         consistency=False)
        assert _comparable(read_run(out)) == _comparable(read_run(tmp_path / "fresh"))
        assert _comparable(resumed) == _comparable(fresh)
        with pytest.raises(RunDirectoryError, match="finished run"):
            evaluate("flaky_cv", "synthetic", dataset_options=SYN, out=out, batch_size=16, consistency=False)
    finally:
        models.unregister("flaky_cv")
        FlakyModel.fail, FlakyModel.calls = True, 0


def test_score_uses_the_same_path(tmp_path, serial_run):
    from vatools.io import write_predictions

    preds = models.get("constant_velocity")().predict(list(SyntheticLoader(**SYN)))
    path = write_predictions(tmp_path / "p.parquet", preds)
    scored = score(path, "synthetic", dataset_options=SYN, executor="local", workers=2)
    assert scored.summary["metrics"] == serial_run.summary["metrics"]


# ------------------------------------------------------------------------------------------ outputs
@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    for model in ("constant_velocity", "ground_truth"):
        evaluate(model, "synthetic", dataset_options=SYN, out=root / model, consistency=False)
    return root


def test_summary_validates_against_its_schema(two_runs):
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema (test extra) is not installed")
    schema = json.loads(resources.files("vatools").joinpath("schemas", "summary.schema.json").read_text())
    for model in ("constant_velocity", "ground_truth"):
        jsonschema.validate(json.loads((two_runs / model / "summary.json").read_text()), schema)
    broken = json.loads((two_runs / "ground_truth" / "summary.json").read_text())
    broken["metrics"]["L2@1s"].pop("protocol")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, schema)


def test_markdown_table_marks_the_best_and_names_the_protocol(two_runs, capsys):
    from vatools.cli import main

    assert main(["table", str(two_runs / "constant_velocity"), f"{two_runs / 'ground_truth'}=GT",
                 "--layout", "planning"]) == 0
    text = capsys.readouterr().out
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    # the oracle is marked privileged and never ranked; with one ranked row left nothing is bold
    assert lines[0].split("|")[1].strip() == "Method" and lines[-1].split("|")[1].strip() == "GT †"
    assert "**" not in text and "† privileged" in text
    assert "protocol vatools" in text
    main(["table", str(two_runs / "constant_velocity"), str(two_runs / "ground_truth"), "--layout", "navsim"])
    assert "PDMS" in capsys.readouterr().out


def test_latex_table_is_structurally_sound(two_runs, capsys):
    from vatools.cli import main

    main(["table", str(two_runs / "constant_velocity"), str(two_runs / "ground_truth"), "--layout", "planning",
          "--format", "latex"])
    tex = capsys.readouterr().out
    for env in ("table", "tabular"):
        assert tex.count(rf"\begin{{{env}}}") == tex.count(rf"\end{{{env}}}") == 1
    spec = re.search(r"\\begin\{tabular\}\{([lrc]+)\}", tex).group(1)
    body = tex.split(r"\midrule")[1].split(r"\bottomrule")[0].strip().splitlines()
    header = tex.split(r"\toprule")[1].split(r"\midrule")[0].strip()
    for row in [header, *body]:
        assert row.endswith(r"\\") and row.count("&") == len(spec) - 1
    assert tex.count("{") == tex.count("}")


def test_tables_refuse_mixed_protocols(tmp_path, two_runs):
    from vatools.tables import build_table

    other = evaluate("constant_velocity", "synthetic", dataset_options=SYN, planning="stp3_legacy", consistency=False)
    mine = read_run(two_runs / "constant_velocity").summary
    with pytest.raises(ValueError, match="mixes protocols"):
        build_table([("a", mine), ("b", other.summary)], "planning")


def test_csv_and_efficiency_layouts(two_runs):
    from vatools.tables import build_table, render_table

    runs = [(m, read_run(two_runs / m).summary) for m in ("constant_velocity", "ground_truth")]
    csv_text = render_table(build_table(runs, "planning"), "csv")
    assert csv_text.splitlines()[0].startswith("Method,L2 1s") and len(csv_text.splitlines()) == 3
    eff = build_table(runs, "efficiency")
    assert eff.rows[0][2] == pytest.approx(1.0) and eff.rows[0][1] > 0


class _Links(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs, self.tags = [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag in ("a", "img"):
            self.refs.append(a.get("href") or a.get("src"))


def test_report_html_links_tables_and_plots(two_runs):
    run = two_runs / "constant_velocity"
    page = (run / "report.html").read_text()
    parser = _Links()
    parser.feed(page)
    assert page.startswith("<!DOCTYPE html>") and parser.tags.count("img") >= 3 and "table" in parser.tags
    for ref in parser.refs:
        assert (run / ref).is_file(), ref
    assert "tables/planning.md" in parser.refs and "plots/horizon.png" in parser.refs
    assert any(r.startswith("plots/bev_") for r in parser.refs)
    # tables are HTML tables (no Markdown in <pre>); every metric is listed once, fractions in %
    assert '<table class="paper">' in page and "<pre>" not in page
    assert page.count('<th scope="row">L2@1s</th>') == 1 and page.count('<th scope="row">l2_at_1s</th>') == 1
    row = page.split('<th scope="row">collision_at_1s</th>')[1].split("</tr>")[0]
    assert "<td>%</td>" in row and "<td>fraction</td>" not in page


def test_report_renders_in_headless_chromium(two_runs, tmp_path):
    import shutil

    import cv2

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (make test installs it where apt-get is available)")
    shot = tmp_path / "report.png"
    page = (two_runs / "constant_velocity" / "report.html").resolve()
    subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    "--window-size=1000,2400", f"--screenshot={shot}", page.as_uri()],
                   capture_output=True, timeout=120, check=True)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (2400, 1000)
    # the plots were loaded and drawn: the model's palette colour (its horizon curve) and the agents' blue
    from vatools.plots import model_colours

    rgb = model_colours(["constant_velocity"])["constant_velocity"]
    bgr = tuple(int(rgb[i:i + 2], 16) for i in (5, 3, 1))
    blue = np.all(np.abs(img.astype(int) - bgr) < 30, axis=-1) | \
        np.all(np.abs(img.astype(int) - (165, 111, 74)) < 30, axis=-1)
    assert blue.sum() > 200


def test_cli_plot_draws_a_sample(two_runs):
    from vatools.cli import main

    run = read_run(two_runs / "ground_truth")
    token = run.per_sample[3]["token"]
    assert main(["plot", str(two_runs / "ground_truth"), "--token", token]) == 0
    png = two_runs / "ground_truth" / "plots" / f"bev_{token}.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------ torch.distributed
def _rank_main(rank, world, port, folder, out):
    import os

    import torch

    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    from vatools.distributed import folder_stats, init_from_env

    r, w = init_from_env("gloo")
    stats = folder_stats(folder, _TinyExtractor(), clips=False, rank=r, world=w, batch_size=3)
    if r == 0:
        np.savez(out, n=stats.n, mean=stats.mean, m2=stats.m2)
    torch.distributed.destroy_process_group()


class _TinyExtractor:
    """A fixed random projection of pooled pixels (the distributed logic does not depend on the network)."""

    protocol = "test"
    weights_sha256 = "0" * 64

    def __call__(self, images):
        x = np.asarray(images, np.float64)[:, ::8, ::8].reshape(len(images), -1) / 255.0
        w = np.random.default_rng(0).normal(size=(x.shape[1], 16))
        return np.tanh(x @ w)


def test_gloo_two_process_statistics_equal_one_process(tmp_path):
    import socket

    import cv2
    import torch.multiprocessing as tmp

    from vatools.distributed import folder_stats

    rng = np.random.default_rng(1)
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(11):
        cv2.imwrite(str(folder / f"{i:03d}.png"), rng.integers(0, 256, (32, 48, 3), dtype=np.uint8))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "rank0.npz"
    tmp.spawn(_rank_main, args=(2, port, str(folder), str(out)), nprocs=2, join=True)
    single = folder_stats(folder, _TinyExtractor(), clips=False)
    got = np.load(out)
    assert int(got["n"]) == single.n == 11
    # same features, merged in another order: equal to float64 rounding
    np.testing.assert_allclose(got["mean"], single.mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got["m2"], single.m2, rtol=0, atol=1e-11)


def test_report_video_is_h264_and_plays_in_headless_chromium(tmp_path):
    # a joint run's report links an H.264 clip of GT beside generated frames; OpenCV decodes it frame for
    # frame and headless Chromium's <video> element loads it and reports its duration
    import shutil

    from vatools.video import load_clip

    evaluate("ground_truth", "synthetic", mode="joint", dataset_options=SYN, out=tmp_path / "gt", consistency=False,
             video_quality=False)
    clips = sorted((tmp_path / "gt" / "videos").glob("*.mp4"))
    assert len(clips) == 1
    page = (tmp_path / "gt" / "report.html").read_text()
    assert f'<video controls loop muted src="videos/{clips[0].name}">' in page
    import av

    with av.open(str(clips[0])) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
    frames = load_clip(clips[0])
    assert len(frames) == 8 and frames[0].shape[1] % 2 == 0
    # the oracle's generated frames are the GT frames: the two halves agree up to compression
    left, right = frames[0][:, :frames[0].shape[1] // 2], frames[0][:, frames[0].shape[1] // 2:]
    assert np.abs(left.astype(int) - right.astype(int)).mean() < 4
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (make test installs it where apt-get is available)")
    probe = tmp_path / "gt" / "probe.html"
    probe.write_text(f'<video id="v" muted src="videos/{clips[0].name}"></video><p id="d">none</p><script>'
                     'const v = document.getElementById("v"); v.addEventListener("loadedmetadata", () => '
                     '{ document.getElementById("d").textContent = "duration " + v.duration; });</script>')
    dom = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--autoplay-policy="
                          "no-user-gesture-required", "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    duration = float(dom.split('<p id="d">duration ')[1].split("<")[0])
    assert duration == pytest.approx(8 * 0.5, abs=0.6)   # 8 frames at 2 Hz
    # the report as Chromium parsed it: its tables are table elements with rows, its video a video element
    report = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom",
                             (tmp_path / "gt" / "report.html").as_uri()], capture_output=True, text=True, timeout=120,
                            check=True).stdout
    import re

    assert report.count('<table class="paper">') >= 2 and re.search(r'<tbody>\s*<tr><th scope="row">', report)
    assert f'src="videos/{clips[0].name}"' in report


def test_index_of_runs_compares_only_runs_on_one_token_list(two_runs, tmp_path):
    from vatools.report import write_index

    cv, gt = (read_run(two_runs / m).summary for m in ("constant_velocity", "ground_truth"))
    other = json.loads(json.dumps(cv))
    other["dataset"]["token_list_sha256"] = "0" * 64          # a run on other samples: its own group
    page = write_index(two_runs, [("cv", cv, "constant_velocity"), ("gt", gt, "ground_truth"),
                                  ("cv elsewhere", other, "constant_velocity")]).read_text()
    parser = _Links()
    parser.feed(page)
    assert "constant_velocity/report.html" in parser.refs and "ground_truth/report.html" in parser.refs
    groups = page.split("<h2>")[1:]
    assert len(groups) == 2
    first, second = groups
    assert '<table class="paper">' in first and '<th scope="row">cv</th>' in first and \
        '<th scope="row">gt †</th>' in first
    assert '<th scope="row">cv elsewhere</th>' in second and '<th scope="row">gt' not in second


def test_plot_overlays_runs_and_marks_a_collision(two_runs):
    from vatools.cli import main
    from vatools.plots import bev_plot, model_colours
    from vatools.registry import open_dataset

    assert main(["plot", str(two_runs / "constant_velocity"), f"{two_runs / 'ground_truth'}=Oracle",
                 "--format", "pdf"]) == 0
    assert (two_runs / "constant_velocity" / "plots" / "horizon_compare.pdf").read_bytes()[:5] == b"%PDF-"
    colours = model_colours(["constant_velocity", "Oracle"])
    assert len(set(colours.values())) == 2 and colours == model_colours(["constant_velocity", "Oracle"])
    run = read_run(two_runs / "constant_velocity")
    row = next(r for r in run.per_sample if r["collision_any"])
    sample = next(s for s in open_dataset("synthetic", **SYN) if s.token == row["token"])
    from vatools.io import read_predictions

    pred = read_predictions(two_runs / "constant_velocity" / "predictions.parquet")[row["token"]]
    fig = bev_plot(sample, pred, row, conventions=run.summary["protocols"]["planning"]["conventions"])
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "colliding ego box and agent" in labels and "ego box 4.084 × 1.85 m" in labels
    first = min(float(k[len("collision_"):-1]) for k, v in row.items()
                if k.startswith("collision_") and k.endswith("s") and k != "collision_any" and v)
    assert any(t.get_text() == f"collision at +{first:g} s" for t in ax.texts)
    assert ax.get_xlabel() == "y (m), left positive"
