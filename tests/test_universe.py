"""UNIVERSE: the visibility-mask invariances (with a negative control), the flow convention, lambda_vid = 0
gradients, training and checkpoints, the plugin, and the demo checkpoint against constant velocity.

Every invariance runs on a model whose zero-initialised layers were perturbed: at adaLN-Zero init every block
is the identity and such tests would pass for any wiring."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from vatools.plugins.universe import Universe, UniverseConfig, UniverseModel, flow
from vatools.plugins.universe.dit import visibility_matrix


@pytest.fixture(scope="module")
def samples(synthetic_samples):
    return synthetic_samples[:3]


def perturbed(**overrides):
    torch.manual_seed(0)
    m = Universe(UniverseConfig.preset("tiny-test", **overrides)).eval()
    m.dit.perturb(0.05)
    return m


@pytest.fixture(scope="module")
def model():
    return perturbed()


@pytest.fixture(scope="module")
def cond(model, samples):
    return model.condition(samples)


def test_the_model_depends_on_its_inputs(model, cond):
    # guard against trivially passing invariance tests: the trajectory must react to the context
    a = model.sample(cond, "trajectory")["A"]
    other = type(cond)(cond.tokens, cond.hist * 0.0 + 1.0, cond.velocity + 3.0, cond.texts, cond.cv, cond.dt_s)
    assert (model.sample(other, "trajectory")["A"] - a).abs().max() > 1e-3


def test_trajectory_only_equals_joint_exactly(model, cond):
    joint = model.sample(cond, "joint")
    traj = model.sample(cond, "trajectory")
    assert torch.equal(traj["A"], joint["A"])                                  # group split: bitwise
    reference = model.sample(cond, "joint", cache=False, attention="mask")     # one call with a boolean mask
    assert (reference["A"] - joint["A"]).abs().max() <= 1e-6


def test_video_only_equals_joint_and_prefill_equals_no_cache(model, cond):
    joint = model.sample(cond, "joint")
    assert torch.equal(model.sample(cond, "video")["V"], joint["V"])
    assert torch.equal(model.sample(cond, "trajectory", cache=False)["A"], model.sample(cond, "trajectory")["A"])


def test_video_noise_leaves_the_trajectory_unchanged_but_not_without_the_mask(model, cond):
    cfg = model.cfg
    shape = (len(cond.tokens), cfg.latent_channels, cfg.fut_latent_frames, *cfg.latent_hw)
    other = {"V": torch.randn(shape, generator=torch.Generator().manual_seed(5)) * 3 + 1}
    assert torch.equal(model.sample(cond, "joint", noise=other)["A"], model.sample(cond, "joint")["A"])
    # negative control: the same weights with full attention let V's noise reach the trajectory
    full = Universe(UniverseConfig.preset("tiny-test", mask="full")).eval()
    full.load_state_dict(model.state_dict())
    a, b = full.sample(cond, "joint"), full.sample(cond, "joint", noise=other)
    assert (a["A"] - b["A"]).abs().max() > 1e-3
    assert (full.sample(cond, "trajectory")["A"] - a["A"]).abs().max() > 1e-3   # and traj-only != joint there


def test_two_dit_variant_keeps_the_invariance(cond, samples):
    m = perturbed(variant="two_dit")
    c = m.condition(samples)
    assert torch.equal(m.sample(c, "trajectory")["A"], m.sample(c, "joint")["A"])
    shared = sum(p.numel() for p in perturbed().dit.backbones.parameters())
    assert sum(p.numel() for p in m.dit.backbones.parameters()) == 2 * shared


def test_visibility_rule_table():
    counts = {"C": 2, "V": 3, "A": 1}
    m = visibility_matrix(counts, "mdvm")
    C, V, A = slice(0, 2), slice(2, 5), slice(5, 6)
    assert m[C, C].all() and not m[C, V].any() and not m[C, A].any()
    assert m[V, C].all() and m[V, V].all() and not m[V, A].any()
    assert m[A, C].all() and m[A, A].all() and not m[A, V].any()
    assert visibility_matrix(counts, "va_open")[V, A].all() and not visibility_matrix(counts, "va_open")[C, V].any()
    assert visibility_matrix(counts, "full").all()


def test_trajectory_loss_has_no_gradient_to_video_inputs(samples):
    m = perturbed()
    cond = m.condition(samples)
    y0, valid, fut = m.targets(samples, cond)
    p = torch.full((3,), 0.4)
    text = m.text_encoder.encode(cond.texts)
    v_in = m.dit.embed_video(flow.noisy(fut, torch.randn_like(fut), p)).detach().requires_grad_(True)
    a_in = m.dit.embed_traj(flow.noisy(y0, torch.zeros_like(y0), p))
    out = m.dit.forward_groups({"C": m.dit.embed_context(cond.hist, cond.velocity), "V": v_in, "A": a_in}, p,
                               text_emb=text)
    l_act = out["A"].pow(2).mean()
    (grad,) = torch.autograd.grad(l_act, v_in, allow_unused=True)
    assert grad is None or torch.count_nonzero(grad) == 0
    # with lambda_vid = 0 the parameter gradients are the same with V present or dropped
    grads = []
    for with_video in (True, False):
        m.zero_grad()
        groups = {"C": m.dit.embed_context(cond.hist, cond.velocity),
                  "A": m.dit.embed_traj(flow.noisy(y0, torch.zeros_like(y0), p))}
        if with_video:
            groups["V"] = m.dit.embed_video(flow.noisy(fut, torch.zeros_like(fut), p))
        m.dit.forward_groups(groups, p, text_emb=m.text_encoder.encode(cond.texts))["A"].pow(2).mean().backward()
        grads.append({n: (q.grad.clone() if q.grad is not None else None) for n, q in m.named_parameters()})
    for name, g in grads[0].items():
        h = grads[1][name]
        if g is None or h is None:
            assert (g is None or not g.any()) and (h is None or not h.any()), name
        else:
            assert torch.equal(g, h), name


def test_flow_sign_convention_and_wan_boundary():
    g = torch.Generator().manual_seed(0)
    y0, eps = torch.randn(4, 8, 3, generator=g), torch.randn(4, 8, 3, generator=g)
    # paper convention: Y_p = (1 - p) eps + p Y0, v = Y0 - eps; one Euler step 0 -> 1 with the oracle lands on Y0
    assert torch.allclose(flow.noisy(y0, eps, torch.zeros(4)), eps)
    assert torch.allclose(flow.euler_step(eps, flow.target(y0, eps), 0.0, 1.0), y0, atol=1e-6)
    # Wan: x = (1 - sigma) x0 + sigma eps with target eps - x0 at t = 1000 sigma, sigma = 1 - p
    p = torch.full((4,), 0.3)
    wan_x = (1 - (1 - 0.3)) * y0 + (1 - 0.3) * eps
    assert torch.allclose(wan_x, flow.noisy(y0, eps, p))
    assert torch.allclose(flow.from_wan_velocity(eps - y0), flow.target(y0, eps))
    assert torch.allclose(flow.wan_timestep(p), torch.full((4,), 700.0))
    # the shifted grid of the release: sigma [1, 0.8333] for 2 steps, ending on data
    np.testing.assert_allclose(1 - flow.p_grid(2, 5.0).numpy(), [1.0, 5 * 0.5 / 3, 0.0], atol=1e-6)


def test_training_writes_a_checkpoint_and_resumes(tmp_path, synthetic_samples):
    from vatools.plugins.universe.checkpoint import load_checkpoint
    from vatools.plugins.universe.train import train

    data = synthetic_samples[:12]
    first = train("tiny-test", data, tmp_path, steps=2, batch_size=4, save_every=1, codec_frames=8)
    state = torch.load(tmp_path / "train_state.pt", weights_only=True)
    assert state["step"] == 2
    model, info = load_checkpoint(tmp_path / first["checkpoint"], sha256=first["sha256"])
    assert info["train"]["steps"] == 2 and model.cfg.name == "tiny-test"
    second = train("tiny-test", data, tmp_path, steps=4, batch_size=4, save_every=1, codec_frames=8, resume=True)
    assert torch.load(tmp_path / "train_state.pt", weights_only=True)["step"] == 4
    assert second["sha256"] != first["sha256"]
    with pytest.raises(ValueError, match="sha256 mismatch"):
        load_checkpoint(tmp_path / first["checkpoint"], sha256=first["sha256"])


def test_plugin_predicts_every_mode_and_does_not_depend_on_the_batch(synthetic_samples):
    m = UniverseModel()                              # the shipped demo checkpoint, sha256-checked
    s = synthetic_samples[:5]
    together = m.predict(s, mode="joint")
    alone = [m.predict([x], mode="joint")[0] for x in s]
    # the noise is per sample, so only float32 matmul blocking (which depends on the batch size) differs
    for a, b in zip(together, alone, strict=True):
        np.testing.assert_allclose(a.trajectory, b.trajectory, atol=1e-5)
        assert np.abs(a.video.astype(int) - b.video.astype(int)).max() <= 1
    traj = m.predict(s, mode="trajectory")
    for a, b in zip(traj, together, strict=True):
        np.testing.assert_array_equal(a.trajectory, b.trajectory)   # trajectory-only == joint, end to end
    video = m.predict(s[:1], mode="video")[0]
    assert video.trajectory is None and video.video.shape == (8, s[0].camera.height, s[0].camera.width, 3)


def test_same_seed_same_predictions_in_a_new_process(synthetic_samples):
    code = ("import json, numpy as np; from vatools.synthetic.loader import SyntheticLoader; "
            "from vatools.plugins.universe import UniverseModel; "
            "s = list(SyntheticLoader(scenes=6, seed=3))[:4]; "
            "print(json.dumps([p.trajectory.tolist() for p in UniverseModel(seed=7).predict(s)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    here = [p.trajectory.tolist() for p in UniverseModel(seed=7).predict(synthetic_samples[:4])]
    assert json.loads(out) == here


def test_demo_checkpoint_beats_constant_velocity_on_unseen_scenes(synthetic_samples):
    # trained on world seed 0's train split; these are world seed 3's scenes, none of which it has seen
    from vatools.runner import evaluate

    kw = dict(dataset_options={"scenes": 6, "seed": 3}, consistency=False, pdms=None)
    uni = evaluate("universe", "synthetic", **kw).summary["metrics"]
    cv = evaluate("constant_velocity", "synthetic", **kw).summary["metrics"]
    assert uni["L2@3s"]["value"] < cv["L2@3s"]["value"]


def test_video_only_run_writes_a_readable_predictions_file(tmp_path):
    from vatools.io import read_predictions
    from vatools.runner import evaluate

    run = evaluate("universe", "synthetic", dataset_options={"scenes": 6, "seed": 3}, mode="video", out=tmp_path,
                   tokens=["syn-3-0000-k03", "syn-3-0000-k04"], video_quality=False)
    assert "L2@3s" not in run.summary["metrics"] and "consistency" in run.summary["skipped"]
    preds = read_predictions(tmp_path / "predictions.parquet")
    p = preds["syn-3-0000-k03"]
    # the generated video is kept losslessly as PNG frames in the run directory
    assert p.trajectory is None and isinstance(p.video, tuple) and p.video[0].endswith("0000.png")
    from vatools.video import load_clip
    assert len(load_clip(p.video)) == 8


def test_shipped_ablation_checkpoint_and_labels():
    novid = UniverseModel(checkpoint="demo-novid")
    assert novid.config.lambda_vid == 0 and novid.label == "UNIVERSE (w.o. video co-training)"
    assert UniverseModel().label == "UNIVERSE" and UniverseModel().checkpoint_sha256
    assert UniverseModel(UniverseConfig.preset("tiny-test", mask="full", variant="two_dit")).label == \
        "UNIVERSE (w.o. mask, Two-DiT)"
    with pytest.raises(FileNotFoundError):
        UniverseModel(checkpoint="no-such-file.safetensors")


@pytest.mark.parametrize("dtype", ["fp32", "bf16"])
def test_placement_device_and_dtype(samples, dtype):
    # the tiny-test model moved through device="cpu" in each dtype: every tensor the sampler makes follows
    # it, trajectory-only equals joint bitwise, and bf16 stays near fp32 (the DiT alone runs in bf16)
    torch.manual_seed(0)
    plugin = UniverseModel("tiny-test", device="cpu", dtype=dtype, steps=3)
    plugin.model.dit.perturb(0.05)
    plugin.model.dit.to(plugin.dtype)
    m = plugin.model
    assert m.device == torch.device("cpu") and m.dit.dtype == {"fp32": torch.float32, "bf16": torch.bfloat16}[dtype]
    assert m.codec.mean.dtype == torch.float32 and m.traj_scale.dtype == torch.float32
    cond = m.condition(samples)
    traj, joint = m.sample(cond, "trajectory"), m.sample(cond, "joint")
    assert traj["A"].dtype == torch.float32 and torch.equal(traj["A"], joint["A"])
    preds = plugin.predict(samples, "trajectory")
    assert all(np.isfinite(p.trajectory).all() for p in preds)
    if dtype == "bf16":
        torch.manual_seed(0)
        ref = Universe(UniverseConfig.preset("tiny-test")).eval()
        ref.dit.perturb(0.05)
        # same weights rounded to bf16: the normalised waypoints agree to bf16's ~1e-2 relative precision
        assert (ref.sample(ref.condition(samples), "trajectory", steps=3)["A"] - traj["A"]).abs().max() < 0.1
    with pytest.raises(ValueError, match="dtype must be one of"):
        UniverseModel("tiny-test", dtype="fp8")


def test_evaluate_places_a_model_that_takes_a_device(monkeypatch):
    from vatools import registry, runner

    assert registry.model_takes("universe", "device") and not registry.model_takes("constant_velocity", "device")
    seen = {}
    real = runner.resolve_model

    def spy(model, **options):
        seen.update(options)
        return real(model, **options)
    monkeypatch.setattr(runner, "resolve_model", spy)
    runner.evaluate("universe", "synthetic", model_options={"config": "tiny-test"}, dataset_options={"scenes": 1},
                    device="cpu", planning=["vatools"], pdms=None, video_quality=False, consistency=False)
    assert seen["device"] == "cpu"


def test_train_ablations_and_the_full_mask_refusal(tmp_path, synthetic_samples, capsys):
    from vatools.cli import main
    from vatools.cli.train import _ablated_config
    from vatools.plugins.universe.checkpoint import load_checkpoint
    from vatools.plugins.universe.train import train

    # the CLI's --mask full --lambda-vid 0.5 --future-frames 4 become these UniverseConfig fields
    cfg = _ablated_config("universe", "tiny-test", {"mask": "full", "lambda_vid": 0.5, "future_frames": 4})
    record = train(cfg, synthetic_samples[:4], tmp_path, steps=1, batch_size=2, codec_frames=4)
    model, _ = load_checkpoint(tmp_path / record["checkpoint"])
    assert (model.cfg.mask, model.cfg.lambda_vid, model.cfg.future_frames) == ("full", 0.5, 4)
    ckpt = tmp_path / record["checkpoint"]
    plugin = UniverseModel(checkpoint=ckpt)
    assert plugin.label == "UNIVERSE (w.o. mask)"
    with pytest.raises(ValueError, match="trained with mask='full'"):
        plugin.predict(synthetic_samples[:1], "trajectory")
    forced = UniverseModel(checkpoint=ckpt, force_trajectory_only=True).predict(synthetic_samples[:1], "trajectory")
    assert forced[0].trajectory.shape == (8, 3)
    assert plugin.predict(synthetic_samples[:1], "joint")[0].video.shape[0] == 4
    # a bad ablation is refused before any data is read
    assert main(["train", "universe", "--config", "tiny-test", "--future-frames", "3",
                 "--out", str(tmp_path / "x")]) == 2
    assert "future_frames 3 is not a multiple of fut_latent_frames 2" in capsys.readouterr().err
    with pytest.raises(SystemExit):                                                         # argparse choices
        main(["train", "universe", "--config", "tiny-test", "--variant", "nope"])


def test_release_loss_weight():
    # DiffSynth's training grid (1000 shifted sigmas, t = 1000 sigma), weight exp(-2 ((t - 500) / 1000)^2)
    # minus its minimum, mean 1: largest at t = 500, ~0 at the grid's ends; a flow time takes its nearest
    # grid timestep
    shift = 5.0
    sig = flow.shifted_sigma(torch.linspace(1.0, 0.003 / 1.002, 1000, dtype=torch.float64), shift)
    t = 1000 * sig
    y = torch.exp(-2 * ((t - 500) / 1000) ** 2)
    y = (y - y.min()) * (1000 / (y - y.min()).sum())
    assert abs(float(y.mean()) - 1.0) < 1e-9
    j = int((t - 500).abs().argmin())
    w = flow.release_loss_weight(torch.tensor([1 - float(sig[j]), 0.0]), shift)
    assert w[0] == pytest.approx(float(y[j]), rel=1e-6) and w[0] == pytest.approx(float(y.max()), rel=1e-3)
    assert w[1] == pytest.approx(float(y[0]), abs=1e-6) and w[1] < 1e-6          # p = 0: t = 1000, the minimum


def test_release_loss_weight_scales_each_sample(samples):
    m = perturbed()
    cond = m.condition(samples)
    y0, valid, fut = m.targets(samples, cond)
    uni = m.loss(cond, y0, valid, fut, generator=torch.Generator().manual_seed(1))
    rel = m.loss(cond, y0, valid, fut, generator=torch.Generator().manual_seed(1), loss_weight="release")
    assert uni["loss"] > 0 and not torch.isclose(uni["l_act"], rel["l_act"])
    with pytest.raises(ValueError, match="loss_weight"):
        m.loss(cond, y0, valid, fut, loss_weight="nope")
