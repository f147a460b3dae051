"""TNN-MO in PyTorch: ResNet backbone, transformer encoder-decoder, 7 component queries, keypoint heads.

The network (after the paper's TNN-MO, a DETR-style keypoint detector):

* **Backbone**: a ResNet written here (torchvision is not used): depth 18, 34
  or 50 (basic / bottleneck blocks), channel ``width`` multiplier, stem stride
  2 (no max-pool) or 4 (conv + max-pool).  The full frame (3 x 480 x 640) is
  first reduced by ``input_downsample`` with an area average (the same 2x2
  block mean the data cache applies).
* **Transformer**: the last stage (stride 32 of the input) projected to
  ``d_model`` tokens with a 2D sine positional encoding, an encoder and a
  decoder (``nn.TransformerEncoderLayer`` / ``nn.TransformerDecoderLayer``,
  pre-norm) and 7 learned queries.
* **Heads**, per query: a presence logit; for queries 0..5, 32 keypoints
  (u, v normalised to the image: ``u_n = (u + 0.5) / W``, so 0 and 1 are the
  image's outer edges at any resolution), 32 visibility logits and 32
  ``log sigma`` [log px at full resolution] of the keypoint error.

Query binding is fixed: query ``i`` <-> component ``i`` of
``vitlctl.scene.ship.COMPONENTS``, query 6 = "no ship in view".  The six
components are distinct objects that each appear at most once per frame, so a
set-prediction loss with Hungarian matching (DETR) would only have to discover
this fixed assignment; binding it removes the matcher, makes the training loss
a plain per-query sum that converges faster, and lets the estimator read
component ``i`` from output ``i`` with no post-hoc matching.

**Keypoint precision: local refinement.**  A regression from a few stride-32
tokens gets keypoints to a few pixels; PnP at 10-15 m range wants ~1 px.  So
the coarse keypoints are refined in ``refine_stages`` steps: a light FPN
builds a stride-4 feature map; for every keypoint the features are sampled
bilinearly at a 3 x 3 pattern around its current estimate (spacing half the
stage's radius), concatenated with a learned per-keypoint embedding and the
query's decoder output, and an MLP predicts a bounded offset (at most
``refine_radius_px`` per stage, full-resolution pixels) and, at the last stage,
the keypoint's ``log sigma``.  The sampling location is detached (as in
Deformable DETR's iterative box refinement), so each stage learns a local
correction and the coarse head keeps its own loss.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

N_QUERIES = 7
N_COMPONENTS = 6
N_KEYPOINTS = 32
FRAME_HEIGHT = 480
FRAME_WIDTH = 640
PIXEL_MEAN = (0.485 * 255, 0.456 * 255, 0.406 * 255)
PIXEL_STD = (0.229 * 255, 0.224 * 255, 0.225 * 255)


@dataclass
class TnnmoModelConfig:
    """Sizes of the network.  Defaults: the CPU-sized configuration the shipped checkpoint uses.

    The paper's full size is ``backbone_depth=50, width=1.0, d_model=256,
    n_heads=8, encoder_layers=6, decoder_layers=6, ffn_dim=2048`` (``PAPER_SIZE``).
    """

    backbone_depth: int = 18
    width: float = 0.5
    stem_stride: int = 4
    input_downsample: int = 2
    d_model: int = 128
    n_heads: int = 4
    encoder_layers: int = 2
    decoder_layers: int = 2
    ffn_dim: int = 512
    dropout: float = 0.0
    refine_channels: int = 64
    refine_hidden: int = 256
    refine_stages: int = 2
    refine_radius_px: list[float] = field(default_factory=lambda: [16.0, 6.0])

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "TnnmoModelConfig":
        known = set(TnnmoModelConfig.__dataclass_fields__)
        return TnnmoModelConfig(**{k: v for k, v in d.items() if k in known})


PAPER_SIZE = TnnmoModelConfig(backbone_depth=50, width=1.0, d_model=256, n_heads=8, encoder_layers=6,
                              decoder_layers=6, ffn_dim=2048)

# --------------------------------------------------------------------------- ResNet


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, c_in: int, c: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.down = None
        if stride != 1 or c_in != c:
            self.down = nn.Sequential(nn.Conv2d(c_in, c, 1, stride, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in: int, c: int, stride: int):
        super().__init__()
        c_out = c * self.expansion
        self.conv1 = nn.Conv2d(c_in, c, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, c, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        self.conv3 = nn.Conv2d(c, c_out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(c_out)
        self.down = None
        if stride != 1 or c_in != c_out:
            self.down = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


_LAYOUT = {18: (BasicBlock, (2, 2, 2, 2)), 34: (BasicBlock, (3, 4, 6, 3)), 50: (Bottleneck, (3, 4, 6, 3))}


class ResNet(nn.Module):
    """ResNet-18/34/50 feature extractor returning the four stages (strides 4, 8, 16, 32 with a stride-4 stem)."""

    def __init__(self, depth: int = 18, width: float = 1.0, stem_stride: int = 4):
        super().__init__()
        if depth not in _LAYOUT:
            raise ValueError(f"backbone_depth: must be one of 18, 34, 50; got {depth}")
        if stem_stride not in (2, 4):
            raise ValueError(f"stem_stride: must be 2 or 4; got {stem_stride}")
        block, counts = _LAYOUT[depth]
        chans = [max(8, int(round(c * width))) for c in (64, 128, 256, 512)]
        stem = [nn.Conv2d(3, chans[0], 7, 2, 3, bias=False), nn.BatchNorm2d(chans[0]), nn.ReLU(inplace=True)]
        if stem_stride == 4:
            stem.append(nn.MaxPool2d(3, 2, 1))
        self.stem = nn.Sequential(*stem)
        self.stages = nn.ModuleList()
        c_in = chans[0]
        for i, (c, n) in enumerate(zip(chans, counts)):
            blocks = []
            for k in range(n):
                blocks.append(block(c_in, c, 2 if (k == 0 and i > 0) else 1))
                c_in = c * block.expansion
            self.stages.append(nn.Sequential(*blocks))
        self.out_channels = [c * block.expansion for c in chans]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for m in self.modules():  # zero-init the last BN of each residual branch (trains faster from scratch)
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)
            elif isinstance(m, Bottleneck):
                nn.init.zeros_(m.bn3.weight)

    def forward(self, x) -> list[torch.Tensor]:
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


# --------------------------------------------------------------------------- positional encoding


def sine_position_encoding(h: int, w: int, dim: int, device=None, temperature: float = 10000.0) -> torch.Tensor:
    """DETR's 2D sine encoding: (h * w, dim), half the channels for y, half for x, normalised to [0, 2 pi]."""
    if dim % 4:
        raise ValueError(f"d_model: must be a multiple of 4 for the 2D sine encoding; got {dim}")
    npf = dim // 2
    y = (torch.arange(h, dtype=torch.float32, device=device) + 0.5) / h * 2 * math.pi
    x = (torch.arange(w, dtype=torch.float32, device=device) + 0.5) / w * 2 * math.pi
    dim_t = temperature ** (2 * (torch.arange(npf, dtype=torch.float32, device=device) // 2) / npf)
    py = y[:, None] / dim_t  # (h, npf)
    px = x[:, None] / dim_t  # (w, npf)
    py = torch.stack([py[:, 0::2].sin(), py[:, 1::2].cos()], dim=2).flatten(1)
    px = torch.stack([px[:, 0::2].sin(), px[:, 1::2].cos()], dim=2).flatten(1)
    pos = torch.cat([py[:, None, :].expand(h, w, npf), px[None, :, :].expand(h, w, npf)], dim=2)
    return pos.reshape(h * w, dim)


# --------------------------------------------------------------------------- the network


class Tnnmo(nn.Module):
    """TNN-MO.  ``forward(frames)`` takes (B, 3, 480, 640) float RGB in [0, 255]; see the module docstring."""

    def __init__(self, cfg: TnnmoModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or TnnmoModelConfig()
        if len(cfg.refine_radius_px) < cfg.refine_stages:
            raise ValueError("refine_radius_px: needs one radius per refine stage")
        self.backbone = ResNet(cfg.backbone_depth, cfg.width, cfg.stem_stride)
        chans = self.backbone.out_channels
        d = cfg.d_model
        self.input_proj = nn.Conv2d(chans[3], d, 1)
        enc = nn.TransformerEncoderLayer(d, cfg.n_heads, cfg.ffn_dim, cfg.dropout, batch_first=True, norm_first=True)
        dec = nn.TransformerDecoderLayer(d, cfg.n_heads, cfg.ffn_dim, cfg.dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(enc, cfg.encoder_layers, enable_nested_tensor=False)
        self.decoder = nn.TransformerDecoder(dec, cfg.decoder_layers, norm=nn.LayerNorm(d))
        self.query_embed = nn.Parameter(torch.randn(N_QUERIES, d) * 0.1)
        self.presence_head = nn.Linear(d, 1)
        self.kp_head = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, d), nn.ReLU(),
                                     nn.Linear(d, N_KEYPOINTS * 2))
        nn.init.zeros_(self.kp_head[-1].weight)
        nn.init.zeros_(self.kp_head[-1].bias)
        self.vis_head = nn.Linear(d, N_KEYPOINTS)
        # FPN to a stride-4 refinement map.
        rc = cfg.refine_channels
        self.lateral = nn.ModuleList([nn.Conv2d(c, rc, 1) for c in chans])
        self.smooth = nn.Sequential(nn.Conv2d(rc, rc, 3, 1, 1), nn.ReLU(inplace=True))
        self.kp_embed = nn.Parameter(torch.randn(N_COMPONENTS * N_KEYPOINTS, 32) * 0.1)
        self.query_to_refine = nn.Linear(d, 64)
        offs = torch.tensor([(a, b) for b in (-1.0, 0.0, 1.0) for a in (-1.0, 0.0, 1.0)])  # 3x3 pattern
        self.register_buffer("pattern", offs, persistent=False)
        self.refiners = nn.ModuleList()
        for _ in range(cfg.refine_stages):
            mlp = nn.Sequential(nn.Linear(9 * rc + 32 + 64, cfg.refine_hidden), nn.ReLU(),
                                nn.Linear(cfg.refine_hidden, cfg.refine_hidden), nn.ReLU(),
                                nn.Linear(cfg.refine_hidden, 3))
            nn.init.zeros_(mlp[-1].weight)
            nn.init.zeros_(mlp[-1].bias)
            self.refiners.append(mlp)
        self.register_buffer("mean", torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(PIXEL_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def input_size(self) -> tuple[int, int]:
        """(height, width) the backbone sees."""
        f = self.cfg.input_downsample
        return FRAME_HEIGHT // f, FRAME_WIDTH // f

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, 480, 640) float in [0, 255] -> the normalised backbone input (area-averaged by ``input_downsample``)."""
        f = self.cfg.input_downsample
        if f > 1 and frames.shape[-2] == FRAME_HEIGHT:
            frames = F.avg_pool2d(frames, f)
        return (frames - self.mean) / self.std

    def forward(self, frames: torch.Tensor, reduced: bool = False) -> dict[str, torch.Tensor]:
        """Network outputs for full frames, or for frames already at ``input_size`` with ``reduced=True``.

        Returns ``presence_logit`` (B, 7), ``kp_coarse`` and ``kp`` (B, 6, 32, 2) normalised (u, v),
        ``vis_logit`` (B, 6, 32), ``log_sigma`` (B, 6, 32) [log px, full resolution] and
        ``kp_stages``: every refinement stage's keypoints (for the loss).
        """
        x = (frames - self.mean) / self.std if reduced else self.preprocess(frames)
        feats = self.backbone(x)
        top = self.input_proj(feats[3])
        b, d, h, w = top.shape
        pos = sine_position_encoding(h, w, d, top.device)
        memory = self.encoder(top.flatten(2).transpose(1, 2) + pos[None])
        tgt = self.query_embed[None].expand(b, -1, -1)
        hs = self.decoder(tgt, memory + pos[None])  # (B, 7, d)
        p = self.lateral[3](feats[3])
        for k in (2, 1, 0):
            p = F.interpolate(p, size=feats[k].shape[-2:], mode="bilinear", align_corners=False) + self.lateral[k](
                feats[k])
        fmap = self.smooth(p)
        # The heads and the refinement run in float32 even under a bfloat16 autocast: keypoints need
        # better than bfloat16's 8-bit mantissa (0.5 / 256 of the image is ~1 px).
        # (The context is entered only under an autocast: traced for ONNX, it corrupts the exported graph.)
        if torch.is_autocast_enabled(frames.device.type):
            with torch.autocast(frames.device.type, enabled=False):
                return self._heads(hs.float(), fmap.float(), b, frames.device)
        return self._heads(hs, fmap, b, frames.device)

    def _heads(self, hs, fmap, b: int, device) -> dict[str, torch.Tensor]:
        presence = self.presence_head(hs).squeeze(-1)
        hc = hs[:, :N_COMPONENTS]
        kp = 0.5 + self.kp_head(hc).view(b, N_COMPONENTS, N_KEYPOINTS, 2)
        vis = self.vis_head(hc)
        out = {"presence_logit": presence, "kp_coarse": kp, "vis_logit": vis}
        qf = self.query_to_refine(hc)[:, :, None, :].expand(b, N_COMPONENTS, N_KEYPOINTS, 64)
        qf = qf.reshape(b, N_COMPONENTS * N_KEYPOINTS, 64)
        emb = self.kp_embed[None].expand(b, -1, -1)
        scale = torch.tensor([1.0 / FRAME_WIDTH, 1.0 / FRAME_HEIGHT], device=device)
        cur = kp.detach().reshape(b, N_COMPONENTS * N_KEYPOINTS, 2)
        stages = []
        log_sigma = None
        for s, mlp in enumerate(self.refiners):
            radius = float(self.cfg.refine_radius_px[s])
            pts = cur[:, :, None, :] + self.pattern[None, None] * (0.5 * radius) * scale  # (B, 192, 9, 2)
            samp = F.grid_sample(fmap, pts * 2.0 - 1.0, mode="bilinear", padding_mode="zeros", align_corners=False)
            samp = samp.permute(0, 2, 3, 1).reshape(b, N_COMPONENTS * N_KEYPOINTS, -1)  # (B, 192, 9 C)
            o = mlp(torch.cat([samp, emb, qf], dim=-1))
            new = cur + torch.tanh(o[..., :2]) * radius * scale
            stages.append(new.view(b, N_COMPONENTS, N_KEYPOINTS, 2))
            log_sigma = o[..., 2].view(b, N_COMPONENTS, N_KEYPOINTS)
            cur = new.detach()
        if stages:
            out["kp"] = stages[-1]
            out["log_sigma"] = log_sigma + 1.0  # e^1 ~ 2.7 px before training
        else:
            out["kp"] = kp
            out["log_sigma"] = torch.full_like(vis, 1.0)
        out["kp_stages"] = stages
        return out


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
