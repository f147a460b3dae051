"""The TNN-MO network and its training loop: shapes, loss decrease on a fixed batch, exact resume, Gaussian-renderer
data mixed into the batches, fine-tuning from a checkpoint."""

import numpy as np
import pytest
import torch

from vitlctl.perception.data import TRAIN_ENVELOPE, CacheSpec, build_cache, downsample
from vitlctl.perception.model import PAPER_SIZE, ResNet, Tnnmo, TnnmoModelConfig, sine_position_encoding
from vitlctl.perception.train import (
    TrainConfig,
    export_weights,
    gaussian_count,
    loss_terms,
    make_batch,
    sample_batch,
    train,
)

TINY = TnnmoModelConfig(backbone_depth=18, width=0.125, input_downsample=4, d_model=32, n_heads=2, encoder_layers=1,
                        decoder_layers=1, ffn_dim=64, refine_channels=16, refine_hidden=32)


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    return build_cache(CacheSpec(n=6, seed=77, factor=4, envelope=TRAIN_ENVELOPE), root=root, workers=1)


def test_output_shapes_for_a_full_frame():
    torch.manual_seed(0)
    m = Tnnmo(TINY).eval()
    with torch.no_grad():
        out = m(torch.rand(2, 3, 480, 640) * 255)
    assert out["presence_logit"].shape == (2, 7)
    assert out["kp_coarse"].shape == out["kp"].shape == (2, 6, 32, 2)
    assert out["vis_logit"].shape == out["log_sigma"].shape == (2, 6, 32)
    assert len(out["kp_stages"]) == TINY.refine_stages
    assert m.input_size == (120, 160)


@pytest.mark.parametrize("depth,channels", [(18, 32), (34, 32), (50, 128)])
def test_resnet_depths_and_strides(depth, channels):
    net = ResNet(depth, width=0.5 if depth < 50 else 0.5, stem_stride=4)
    feats = net(torch.zeros(1, 3, 64, 96))
    assert [f.shape[-2:] for f in feats] == [(16, 24), (8, 12), (4, 6), (2, 3)]
    assert feats[0].shape[1] == channels
    n_blocks = sum(len(s) for s in net.stages)
    assert n_blocks == {18: 8, 34: 16, 50: 16}[depth]


def test_paper_size_config_builds():
    m = Tnnmo(PAPER_SIZE)
    assert len(m.encoder.layers) == 6 and len(m.decoder.layers) == 6
    assert m.query_embed.shape == (7, 256)
    assert m.backbone.out_channels[-1] == 2048


def test_sine_position_encoding_is_bounded_and_distinct():
    pe = sine_position_encoding(8, 10, 64)
    assert pe.shape == (80, 64) and float(pe.abs().max()) <= 1.0
    d = torch.cdist(pe, pe) + torch.eye(80) * 10
    assert float(d.min()) > 0.1  # every token has its own code


def test_downsample_is_the_models_area_average():
    img = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    small = downsample(img, 2)
    pooled = torch.nn.functional.avg_pool2d(torch.from_numpy(img).permute(2, 0, 1)[None].float(), 2)[0]
    assert np.max(np.abs(small.astype(float) - pooled.permute(1, 2, 0).numpy())) <= 0.5


def test_targets_from_the_cache(tiny_cache):
    b = make_batch(tiny_cache, np.arange(4))
    assert b.images.shape == (4, 3, 120, 160)
    vis = b.visible > 0
    assert torch.all(b.coord_w[vis] == 1.0)  # every visible keypoint is trained at full weight
    assert torch.all((b.uv_n[vis] >= 0) & (b.uv_n[vis] <= 1))
    assert torch.all(b.presence.sum(-1) >= 1)  # some component, or the "no object" query


def test_a_few_steps_decrease_the_loss_on_a_fixed_batch(tiny_cache):
    torch.manual_seed(0)
    m = Tnnmo(TINY)
    opt = torch.optim.AdamW(m.parameters(), lr=2e-3)
    batch = make_batch(tiny_cache, np.arange(4))
    losses = []
    for _ in range(8):
        terms = loss_terms(m(batch.images, reduced=True), batch)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(float(terms["total"].detach()))
    assert losses[-1] < 0.8 * losses[0], losses


def _cfg(**kw):
    base = dict(steps=4, batch_size=2, lr=1e-3, warmup_steps=1, checkpoint_every=2, val_every=100, val_frames=2,
                bf16=False, threads=1, model=TINY)
    base.update(kw)
    return TrainConfig(**base)


def test_resume_restores_step_optimizer_and_gives_the_same_weights(tiny_cache, tmp_path):
    caches = (tiny_cache, tiny_cache)
    train(_cfg(), tmp_path / "straight", caches=caches, progress=False, log=lambda m: None)
    train(_cfg(), tmp_path / "broken", caches=caches, progress=False, log=lambda m: None, stop_after=2)
    ck2 = torch.load(tmp_path / "broken" / "checkpoints" / "last.pt", weights_only=True)
    assert ck2["step"] == 2
    assert len(ck2["optimizer"]["state"]) > 0
    assert all(int(s["step"]) == 2 for s in ck2["optimizer"]["state"].values())
    train(None, tmp_path / "broken", resume=tmp_path / "broken", caches=caches, progress=False, log=lambda m: None)
    a = torch.load(tmp_path / "straight" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "broken" / "checkpoints" / "last.pt", weights_only=True)
    assert a["step"] == b["step"] == 4
    for k in a["model"]:
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-6), k
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.allclose(sa["exp_avg"], sb["exp_avg"], atol=1e-7)
    assert (tmp_path / "broken" / "val.csv").exists() and (tmp_path / "broken" / "val.png").exists()


@pytest.fixture(scope="module")
def tiny_gaussian_cache(tmp_path_factory):
    """The first frames of ``tiny_cache``'s data set (same seed, same poses), rendered by the Gaussian renderer."""
    root = tmp_path_factory.mktemp("gcache")
    return build_cache(CacheSpec(n=3, seed=77, factor=4, envelope=TRAIN_ENVELOPE, renderer="gaussian"), root=root,
                       workers=1)


def test_a_gaussian_spec_renders_with_the_gaussian_renderer(tiny_cache, tiny_gaussian_cache):
    from vitlctl.perception import data
    from vitlctl.render.gaussian import GaussianRenderer

    mesh = CacheSpec(n=3, seed=77, factor=4, envelope=TRAIN_ENVELOPE)
    gauss = CacheSpec(n=3, seed=77, factor=4, envelope=TRAIN_ENVELOPE, renderer="gaussian")
    assert mesh.key() != gauss.key() and gauss.key().startswith("gaussian-") and mesh.key().startswith("n3-")
    with pytest.raises(ValueError):
        CacheSpec(n=3, seed=77, factor=4, envelope=TRAIN_ENVELOPE, renderer="raytracer")
    # same poses and keypoints as the mesh frames of the seed, other pixels
    np.testing.assert_allclose(tiny_gaussian_cache.T_SC, tiny_cache.T_SC[:3])
    np.testing.assert_array_equal(tiny_gaussian_cache.visible, tiny_cache.visible[:3])
    g = np.asarray(tiny_gaussian_cache.images, np.float32)
    m = np.asarray(tiny_cache.images[:3], np.float32)
    assert g.shape == m.shape == (3, 120, 160, 3)
    assert np.abs(g - m).mean() > 2.0
    # and they are what the Gaussian renderer gives for those frames
    renderer = data._RENDERERS["gaussian"]
    assert isinstance(renderer, GaussianRenderer)
    again = data.render_sample(renderer, TRAIN_ENVELOPE, 77, 1, 4).image.astype(np.float32)
    assert np.abs(again - g[1]).max() <= 1.0


def test_the_mix_samples_both_caches_in_proportion(tiny_cache, tiny_gaussian_cache):
    rng = np.random.default_rng(0)
    counts = [gaussian_count(16, 0.3, rng) for _ in range(2000)]
    assert set(counts) == {4, 5} and abs(np.mean(counts) - 4.8) < 0.1
    assert gaussian_count(16, 0.5, np.random.default_rng(0)) == 8
    b = sample_batch(np.random.default_rng(1), 4, tiny_cache, tiny_gaussian_cache, 0.5)
    assert b.images.shape == (4, 3, 120, 160)
    imgs = b.images.permute(0, 2, 3, 1).numpy()

    def hits(cache):
        return sum(any(np.array_equal(im, np.asarray(c, np.float32)) for c in cache.images) for im in imgs)

    assert hits(tiny_cache) == 2 and hits(tiny_gaussian_cache) == 2
    # no Gaussian share: the same draws as the mesh-only loop
    a = sample_batch(np.random.default_rng(2), 4, tiny_cache, tiny_gaussian_cache, 0.0)
    ref = make_batch(tiny_cache, np.random.default_rng(2).choice(len(tiny_cache), 4, replace=False))
    assert torch.equal(a.images, ref.images)


def test_mixed_training_validates_both_renderers_and_fine_tunes_from_a_checkpoint(tiny_cache, tiny_gaussian_cache,
                                                                                   tmp_path):
    caches = (tiny_cache, tiny_cache, tiny_gaussian_cache, tiny_gaussian_cache)
    row = train(_cfg(steps=2, gaussian_fraction=0.5), tmp_path / "mix", caches=caches, progress=False,
                log=lambda m: None)
    assert "kp_err_px_median" in row and "gaussian_kp_err_px_median" in row
    weights = export_weights(tmp_path / "mix" / "checkpoints" / "last.pt", tmp_path / "w.pt")
    # fine-tune: the run starts from those weights (a vanishing learning rate keeps them) with its own step count
    cfg = _cfg(steps=1, lr=1e-12, init=str(weights), model=TnnmoModelConfig())
    train(cfg, tmp_path / "tuned", caches=caches[:2], progress=False, log=lambda m: None)
    ck = torch.load(tmp_path / "tuned" / "checkpoints" / "last.pt", weights_only=True)
    ref = torch.load(weights, weights_only=True)
    assert ck["step"] == 1 and ck["model_config"] == ref["model_config"]
    for k, v in ref["state_dict"].items():
        if v.is_floating_point() and "running_" not in k:  # parameters (a train-mode step moves BN statistics)
            assert torch.allclose(ck["model"][k].float(), v.float(), atol=1e-6), k


class _Payload:
    """Unpickling this would call os.getcwd: what a checkpoint that runs code looks like."""

    def __reduce__(self):
        import os

        return (os.getcwd, ())


def test_every_bad_checkpoint_is_one_line_naming_the_file_and_code_is_never_run(tmp_path, cli):
    from pathlib import Path

    from vitlctl.perception.train import CheckpointError, load_model, read_checkpoint

    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "tnnmo_cpu.pt"
    model, ck = load_model(shipped)  # the shipped checkpoints are plain tensors and values
    assert ck["kind"] == "tnnmo-weights" and sum(p.numel() for p in model.parameters()) == 4_364_167
    cut = tmp_path / "cut.pt"
    cut.write_bytes(shipped.read_bytes()[:1_000_000])
    noise = tmp_path / "noise.pt"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    code = tmp_path / "code.pt"
    torch.save({"model_config": {}, "state_dict": {}, "x": _Payload()}, code)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    wrong = tmp_path / "wrong.pt"
    torch.save({"model_config": {"d_model": 64}, "state_dict": {"nope": torch.zeros(2)}}, wrong)
    (tmp_path / "folder.pt").mkdir()
    says = {cut: "not a readable checkpoint (truncated or corrupt", noise: "not a readable checkpoint",
            code: "refused: not plain tensors and values", other: "not a TNN-MO checkpoint",
            wrong: "its weights do not fit its network", tmp_path / "folder.pt": "is a folder",
            tmp_path / "none.pt": "no such checkpoint"}
    for path, text in says.items():
        with pytest.raises(CheckpointError) as info:
            load_model(path)
        msg = str(info.value)
        assert msg.startswith(f"{path}: ") and text in msg and "\n" not in msg, msg
    with pytest.raises(CheckpointError):
        read_checkpoint(code)
    out = cli("eval", "perception", "-n", "1", "--checkpoint", str(code))
    text = out.stdout + out.stderr
    assert out.returncode == 2 and f"{code}: refused" in text and "Traceback" not in text, text


def test_training_uses_bfloat16_only_where_the_machine_computes_it_natively(monkeypatch):
    import types

    from vitlctl.perception.train import native_bf16

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for native in (False, True):
        monkeypatch.setattr(torch.ops, "mkldnn", types.SimpleNamespace(_is_mkldnn_bf16_supported=lambda n=native: n))
        assert native_bf16() is native
    monkeypatch.setattr(torch.ops, "mkldnn", types.SimpleNamespace())  # a torch without the check: float32
    assert native_bf16() is False
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert native_bf16() is True
