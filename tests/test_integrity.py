"""Evaluation integrity: models see inputs only, tables compare only what compares, validate == score."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

from vatools import evaluate, registry, score
from vatools.cli import main
from vatools.errors import ConfigError, PredictionsFileError
from vatools.schema import Prediction
from vatools.tables import build_table, latex_escape, render_table

OPTS = {"scenes": 3, "seed": 5}


# ------------------------------------------------------------------------------------------- model inputs
class Peeker:
    """A model that tries to read the answer."""

    name, modes = "peeker", ("trajectory",)

    def predict(self, samples, mode="trajectory"):
        return [Prediction(s.token, s.trajectory, s.trajectory_dt_s) for s in samples]


class Honest:
    """A model that reads every input field (and nothing else)."""

    name, modes = "honest", ("trajectory",)
    seen: list = []

    def predict(self, samples, mode="trajectory"):
        out = []
        for s in samples:
            Honest.seen.append((type(s).__name__, s.command, s.command_privileged, len(s.history_frames),
                                s.history_timestamps_us.tolist(), s.camera is not None, s.horizon))
            t = s.trajectory_dt_s * np.arange(1, s.horizon + 1)
            out.append(Prediction(s.token, np.c_[t[:, None] * s.ego_velocity[None], np.zeros(s.horizon)],
                                  s.trajectory_dt_s))
        return out


def test_a_model_cannot_read_the_future():
    registry.models.register("peeker", Peeker)
    try:
        for field in ("trajectory", "future_frames", "agents", "trajectory_valid", "drivable_area"):
            Peeker.predict = (lambda self, samples, mode="trajectory", f=field:
                              [getattr(samples[0], f)])
            with pytest.raises(AttributeError, match=f"'{field}' is a target, not a model input"):
                evaluate("peeker", "synthetic", dataset_options=OPTS)
    finally:
        registry.models.unregister("peeker")


def test_a_model_sees_every_input_and_the_oracle_is_marked_privileged(tmp_path):
    registry.models.register("honest", Honest)
    try:
        r = evaluate("honest", "synthetic", dataset_options=OPTS, out=tmp_path / "honest")
    finally:
        registry.models.unregister("honest")
    kind, command, privileged, n_frames, stamps, has_camera, horizon = Honest.seen[0]
    assert kind == "ModelInput" and command in ("left", "straight", "right") and privileged is False
    # history timestamps: 4 frames 0.5 s apart, the last is the anchor
    assert n_frames == 4 and np.diff(stamps).tolist() == [500_000] * 3 and has_camera and horizon == 8
    assert r.summary["model"]["privileged"] is False
    gt = evaluate("ground_truth", "synthetic", dataset_options=OPTS, out=tmp_path / "gt")
    assert gt.summary["model"]["privileged"] is True
    table = render_table(build_table([("honest", r.summary), ("oracle", gt.summary)], "planning"), "md")
    assert "| oracle †" in table and "privileged: the model saw the ground truth" in table


def test_loaders_split_inputs_from_targets():
    from vatools.synthetic.loader import SyntheticLoader

    loader = SyntheticLoader(**OPTS)
    token = loader.tokens()[0]
    x, y, s = loader.inputs(token), loader.targets(token), loader.get(token)
    assert x.token == y.token == token and np.array_equal(y.trajectory, s.trajectory)
    assert x.history_frames == s.history_frames and not hasattr(x, "future_frames")


def test_inputs_folder_holds_nothing_of_the_future(tmp_path, capsys):
    out = tmp_path / "inputs"
    assert main(["inputs", "--scenes", "3", "--seed", "5", "--split", "all", "--out", str(out)]) == 0
    from vatools.loaders.inputs_folder import read_model_inputs
    from vatools.synthetic.loader import SyntheticLoader

    loader = SyntheticLoader(**OPTS)
    back = read_model_inputs(out)
    assert [m.token for m in back] == loader.tokens() == (out / "tokens.txt").read_text().split()
    first = loader.get(loader.tokens()[0])
    assert np.array_equal(back[0].ego_velocity, first.ego_velocity) and back[0].camera == first.camera
    # copied history frames only: as many files as history frames, none of the future frames' files
    files = [p for p in (out / "frames").rglob("*") if p.is_file()]
    assert len(files) == sum(len(m.history_frames) for m in back)
    import pyarrow.parquet as pq

    columns = pq.read_table(out / "inputs.parquet").column_names
    assert not {"trajectory", "future_frames", "agents_centers", "drivable_area"} & set(columns)
    # a model outside vatools: read the inputs, write predictions, score them
    rows = [{"token": m.token, "dt_s": m.trajectory_dt_s,
             "trajectory": [[float(m.ego_velocity[0] * m.trajectory_dt_s * k), 0.0, 0.0] for k in
                            range(1, m.horizon + 1)]} for m in back]
    (tmp_path / "p.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["score", str(tmp_path / "p.jsonl"), "--scenes", "3", "--seed", "5", "--split", "all",
                 "--pdms", "none"]) == 0


# ------------------------------------------------------------------------------------------------- tables
def _summary(name="m", *, dataset="synthetic", split="test", tokens="a" * 64, n=144, l2=1.0, privileged=False,
             protocol="vatools"):
    metrics = {k: {"value": l2 * (i + 1) / 10, "unit": "m", "higher_is_better": False, "n": n,
                   "protocol": {"name": protocol, "version": 1}}
               for i, k in enumerate(("L2@1s", "L2@2s", "L2@3s", "L2@avg", "Col@1s", "Col@2s", "Col@3s", "Col@avg"))}
    metrics.update({f"uniad_legacy/{k}": {**v, "value": v["value"] * 2, "protocol": {"name": "uniad_legacy",
                                                                                     "version": 1}}
                    for k, v in list(metrics.items())})
    return {"model": {"name": name, "privileged": privileged}, "config": {"mode": "trajectory"},
            "dataset": {"name": dataset, "split": split, "num_samples": n, "token_list_sha256": tokens},
            "protocols": {"planning": {"name": protocol, "version": 1,
                                       "also": [{"name": "uniad_legacy", "version": 1}]}},
            "metrics": metrics}


@pytest.mark.parametrize("other, what", [
    (dict(n=768, tokens="b" * 64, split=None), "different samples"),
    (dict(dataset="nuscenes"), "different samples"),
    (dict(split="val"), "different samples"),
])
def test_tables_refuse_runs_on_different_samples(other, what):
    with pytest.raises(ConfigError, match=what):
        build_table([("A", _summary()), ("B", _summary(**other))], "planning")
    # allowed on request, and then each row says its n
    table = build_table([("A", _summary()), ("B", _summary(**other))], "planning", allow_different_tokens=True)
    assert table.header[-1] == "n" and [r[-1] for r in table.rows] == [144, other.get("n", 144)]


def test_duplicate_labels_are_an_error_in_every_layout():
    for layout in ("planning", "efficiency", "consistency"):
        with pytest.raises(ConfigError, match="duplicate row labels"):
            build_table([("A", _summary()), ("A", _summary(l2=2.0))], layout)


def test_reference_rows_are_never_best_and_an_empty_layout_is_an_error():
    runs = [("A", _summary(l2=2.0)), ("B", _summary(l2=3.0)), ("GT", _summary(l2=0.0, privileged=True))]
    table = build_table(runs, "planning")
    assert {i for i, _ in table.best} == {0} and table.rows[2][0] == "GT †"
    with pytest.raises(ConfigError, match="has no value"):
        build_table(runs, "navsim")


def test_secondary_presets_and_the_conventions_layout():
    runs = [("A", _summary(l2=2.0)), ("B", _summary(l2=3.0))]
    table = build_table(runs, "planning", protocol="uniad_legacy")
    assert table.rows[0][1] == pytest.approx(0.4) and "protocol uniad_legacy" in table.caption
    with pytest.raises(ConfigError, match="not scored under planning protocol 'vad_legacy'"):
        build_table(runs, "planning", protocol="vad_legacy")
    conv = build_table(runs[:1], "conventions")
    assert [r[0] for r in conv.rows] == ["A [vatools]", "A [uniad_legacy]"] and conv.rows[1][1] == pytest.approx(0.4)


def test_captions_state_n_and_latex_escapes_every_special_character():
    runs = [("Ours #1 ~ ^", _summary(l2=2.0)), ("50% & more_{x}$\\", _summary(l2=3.0))]
    table = build_table(runs, "planning")
    assert "n = 144" in table.caption
    tex = render_table(table, "latex")
    body = tex.split(r"\midrule")[1].split(r"\bottomrule")[0]
    assert r"Ours \#1 \textasciitilde{} \textasciicircum{}" in body
    assert r"50\% \& more\_\{x\}\$\textbackslash{}" in body
    # structurally sound: balanced environments and braces, the same number of cells in every row
    assert tex.count(r"\begin{") == tex.count(r"\end{") == 2
    unescaped = re.sub(r"\\[{}]", "", tex)
    assert unescaped.count("{") == unescaped.count("}")
    rows = [ln for ln in tex.splitlines() if ln.endswith(r"\\")]
    assert len({ln.replace(r"\&", "").count("&") for ln in rows}) == 1
    assert latex_escape("\\") == r"\textbackslash{}"
    csv = render_table(build_table([("=cmd()", _summary())], "planning"), "csv")
    assert "\n'=cmd()," in csv


def test_cli_table_refusal_is_one_line(tmp_path, capsys):
    for name, summary in (("a", _summary("a")), ("b", _summary("b", tokens="c" * 64))):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps(summary))
    assert main(["table", str(tmp_path / "a"), str(tmp_path / "b")]) == 2
    assert "different samples" in capsys.readouterr().err
    assert main(["table", str(tmp_path / "a"), str(tmp_path / "b"), "--allow-different-tokens"]) == 0


# ---------------------------------------------------------------------------------- validate == score
def _good_rows():
    from vatools.synthetic.loader import SyntheticLoader

    rows = []
    for s in SyntheticLoader(**OPTS):
        t = s.trajectory_dt_s * np.arange(1, 9)
        rows.append({"token": s.token, "dt_s": 0.5, "trajectory": [[float(5 * k), 0.0, 0.0] for k in t]})
    return rows


def _corpus():
    """Crafted files: ``(name, writer(rows) -> lines or bytes, extra CLI args)``."""
    def edit(fn):
        def apply(rows):
            rows = copy.deepcopy(rows)
            fn(rows)
            return rows
        return apply

    def text(lines):
        return lambda rows: lines(rows)

    return {
        "good": (edit(lambda r: None), []),
        "good_xy_only_planning": (edit(lambda r: [x.update(trajectory=[p[:2] for p in x["trajectory"]]) for x in r]),
                                  ["--pdms", "none"]),
        "xy_only_with_pdms": (edit(lambda r: [x.update(trajectory=[p[:2] for p in x["trajectory"]]) for x in r]), []),
        "dt_quarter": (edit(lambda r: [x.update(dt_s=0.25) for x in r]), []),
        "six_poses_pdms": (edit(lambda r: [x.update(trajectory=x["trajectory"][:6]) for x in r]), []),
        "good_six_poses_without_pdms": (edit(lambda r: [x.update(trajectory=x["trajectory"][:6]) for x in r]),
                                        ["--pdms", "none"]),
        "five_poses": (edit(lambda r: [x.update(trajectory=x["trajectory"][:5]) for x in r]), ["--pdms", "none"]),
        "misnamed_column": (edit(lambda r: [x.update(trajectroy=x.pop("trajectory")) for x in r]), []),
        "missing_dt": (edit(lambda r: [x.pop("dt_s") for x in r]), []),
        "nan": (edit(lambda r: r[3]["trajectory"][2].__setitem__(0, float("nan"))), []),
        "string_value": (edit(lambda r: r[1]["trajectory"][0].__setitem__(1, "1.0")), []),
        "duplicate": (edit(lambda r: r.append(dict(r[0]))), []),
        "unknown_token": (edit(lambda r: r.append({**r[0], "token": "nope"})), []),
        "missing_token": (edit(lambda r: r.pop()), []),
        "row_width_mixed": (edit(lambda r: r[2].update(trajectory=[p[:2] for p in r[2]["trajectory"]])), []),
        "empty_trajectory": (edit(lambda r: r[0].update(trajectory=[])), []),
        "negative_dt": (edit(lambda r: r[0].update(dt_s=-0.5)), []),
        "bool_dt": (edit(lambda r: r[0].update(dt_s=True)), []),
        "bad_mode": (edit(lambda r: r[0].update(mode="dreaming")), []),
        "video_missing": (edit(lambda r: r[0].update(video_path="nowhere.mp4")), []),
        "bad_json_lines": (text(lambda r: [json.dumps(x) for x in r[:-2]] + ["{not json", "[1, 2]"]), []),
        "not_utf8": (lambda r: b"\xff\xfe\x00garbage", []),
        "video_only_rows_mixed": (edit(lambda r: r[0].update(trajectory=None, video_path="x.mp4")), []),
    }


@pytest.mark.parametrize("name", sorted(_corpus()))
def test_validate_accepts_exactly_what_score_scores(tmp_path, name, capsys):
    writer, extra = _corpus()[name]
    content = writer(_good_rows())
    path = tmp_path / f"{name}.jsonl"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text("".join((line if isinstance(line, str) else json.dumps(line)) + "\n" for line in content))
    common = ["--dataset", "synthetic", "--scenes", "3", "--seed", "5", "--split", "all", *extra]
    valid = main(["validate", str(path), *common]) == 0
    report = capsys.readouterr().out
    try:
        score(path, "synthetic", dataset_options=OPTS, split="all", pdms=None if "--pdms" in extra else "navsim_v1.1")
        scored = True
    except PredictionsFileError as exc:
        scored, error = False, exc
    assert valid == scored, report
    assert valid == name.startswith("good"), report
    if not valid:
        # score's error names a problem validate lists (its token, or the missing tokens)
        assert (f"token {error.token!r}" in report) if error.token else ("no prediction" in report or
                                                                          error.reason.split(" (and")[0] in report)


def test_validate_reports_every_bad_json_line_and_the_misspelt_column(tmp_path, capsys):
    rows = _good_rows()
    path = tmp_path / "p.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows[:-2]) + "{not json\n[1, 2]\n")
    main(["validate", str(path)])
    out = capsys.readouterr().out
    n = len(rows) - 2   # the good lines, then the two bad ones: both are reported
    assert f"line {n + 1}: invalid JSON" in out and f"line {n + 2}: expected a JSON object" in out
    path.write_text("".join(json.dumps({**{k: v for k, v in r.items() if k != "trajectory"},
                                        "trajectroy": r["trajectory"]}) + "\n" for r in rows))
    main(["validate", str(path)])
    out = capsys.readouterr().out
    assert "column 'trajectroy': unknown column (did you mean 'trajectory'?)" in out
    assert "'trajectroy' looks like a misspelling of it" in out


def test_score_records_the_file_hash_and_the_label(tmp_path):
    path = tmp_path / "mine.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in _good_rows()))
    r = score(path, "synthetic", dataset_options=OPTS, split="all", pdms=None, label="Ours")
    from vatools.results import file_sha256

    assert r.summary["model"]["checkpoint_sha256"] == file_sha256(path) and r.summary["model"]["label"] == "Ours"
