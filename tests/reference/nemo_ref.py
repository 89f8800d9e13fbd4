"""The project's own PyTorch reference of the NeMO model at inference.

Written from docs/reference-model.md; module and parameter names are chosen so that
state_dict() has exactly the keys and shapes of the published model (nemolib `Model`),
including its quirks: the shared point encoder appears as `point_encoder.*` and
`nemo.point_encoder.*`; `backbone.mask_token`, `nemo.cross_view_encoder.pixel_emb` and
`.cam_emb` are stored but unused; BatchNorm carries running stats and
`num_batches_tracked`; `scratch.refinenet4` has no `resConfUnit1`.

Every width, depth and count is a field of `Arch`; the defaults are the published values
(including those the published code hard-codes: DPT features 256, backbone_out hidden 512,
37x37 position grid, point encoder 8x128, UDF 16x512), so that small test models can be
small in every width. Rules kept from the published model: DINOv2 heads = D/64,
NeMO attention layers 8 heads with FFN 4d, the DPT head works on 16x16 blocks per token.
"""
import math
from dataclasses import dataclass, field, asdict

import torch
import torch.nn as nn
import torch.nn.functional as F

INF = float("inf")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class Arch:
    img_size: int = 224            # S (dataset.img_size)
    patch: int = 14                # P (model.patch_size)
    vit_dim: int = 768             # D, heads = D / 64
    vit_depth: int = 12
    vit_mlp_ratio: int = 4
    pos_grid: int = 37             # DINOv2 position grid side (518 / 14)
    d: int = 768                   # model.backbone_out_dim: NeMO and decoder token width
    backbone_out_hidden: int = 512
    pos_enc_length: int = 36       # 0: no positional encoding
    point_hidden: int = 128
    point_layers: int = 8
    udf_hidden: int = 512
    udf_layers: int = 16
    encoder_layers: int = 1
    lifting_decoder_layers: int = 2
    lifting_cross_attention_layers: int = 1
    lifting_self_attention_layers: int = 1
    decoder_layers: int = 2
    cross_attention_layers: int = 1
    self_attention_layers: int = 1
    norm_first: bool = False
    dpt_features: int = 256
    dpt_last_dim: int = 32
    out_channels: int = 8          # model.dpt_output_channel
    depth_mode: tuple = ("tanh", -1.0, 1.0)
    conf_mode: tuple = ("tanh", 1.0, 2.0)
    num_cam_emb: int = 32
    backbone_type: str = "vitb14"  # nominal for test models; widths come from shapes

    @property
    def g(self):
        return self.img_size // self.patch

    def config(self):
        """The checkpoint config (hyper_parameters.config) as a plain nested dict."""
        return {
            "dataset": {"img_size": self.img_size},
            "model": {
                "backbone_name": "dinov2",
                "backbone_type": self.backbone_type,
                "backbone_fix": True,
                "backbone_out_dim": self.d,
                "pos_enc_length": self.pos_enc_length,
                "encoder_layers": self.encoder_layers,
                "lifting_decoder_layers": self.lifting_decoder_layers,
                "lifting_cross_attention_layers": self.lifting_cross_attention_layers,
                "lifting_self_attention_layers": self.lifting_self_attention_layers,
                "norm_first": self.norm_first,
                "use_flash_attn": False,
                "decoder_layers": self.decoder_layers,
                "cross_attention_layers": self.cross_attention_layers,
                "self_attention_layers": self.self_attention_layers,
                "head_type": "dpt",
                "dpt_output_channel": self.out_channels,
                "dpt_depth_mode": list(self.depth_mode),
                "dpt_conf_mode": list(self.conf_mode),
                "patch_size": self.patch,
            },
        }

    @staticmethod
    def from_weights(config, shapes):
        """Arch from a config dict and {name: shape} of a state dict (widths from shapes)."""
        m = config["model"]
        s = {k: tuple(v) for k, v in shapes.items()}
        pos = s["backbone.pos_embed"]
        depth = 0
        while f"backbone.blocks.{depth}.norm1.weight" in s:
            depth += 1
        D = pos[2]
        return Arch(
            img_size=int(config["dataset"]["img_size"]), patch=int(m["patch_size"]),
            vit_dim=D, vit_depth=depth,
            vit_mlp_ratio=s["backbone.blocks.0.mlp.fc1.weight"][0] // D,
            pos_grid=int(round(math.sqrt(pos[1] - 1))), d=int(m["backbone_out_dim"]),
            backbone_out_hidden=s.get("backbone_out.out_conv.0.weight", (512,))[0],
            pos_enc_length=int(m["pos_enc_length"]),
            point_hidden=s["point_encoder.skip_mlp.input_layer.weight"][0],
            point_layers=sum(1 for k in s if k.startswith("point_encoder.skip_mlp.hidden_layers.") and k.endswith(".0.weight")),
            udf_hidden=s["nemo.nudf.skip_mlp.input_layer.weight"][0],
            udf_layers=sum(1 for k in s if k.startswith("nemo.nudf.skip_mlp.hidden_layers.") and k.endswith(".0.weight")),
            encoder_layers=int(m["encoder_layers"]),
            lifting_decoder_layers=int(m["lifting_decoder_layers"]),
            lifting_cross_attention_layers=int(m["lifting_cross_attention_layers"]),
            lifting_self_attention_layers=int(m["lifting_self_attention_layers"]),
            decoder_layers=int(m["decoder_layers"]),
            cross_attention_layers=int(m["cross_attention_layers"]),
            self_attention_layers=int(m["self_attention_layers"]),
            norm_first=bool(m["norm_first"]),
            dpt_features=s["dense_xyz_mapping.regression_head.dpt.scratch.layer1_rn.weight"][0],
            dpt_last_dim=s["dense_xyz_mapping.regression_head.dpt.head.2.weight"][0],
            out_channels=int(m["dpt_output_channel"]),
            depth_mode=tuple(_mode(m["dpt_depth_mode"])), conf_mode=tuple(_mode(m["dpt_conf_mode"])),
            num_cam_emb=s["nemo.cross_view_encoder.cam_emb"][0],
            backbone_type=m["backbone_type"],
        )


def _mode(m):
    # JSON stores non-finite bounds as the strings "inf", "-inf", "nan"; float() parses both forms.
    return [str(m[0]), float(m[1]), float(m[2])]


# ---------------------------------------------------------------- preprocessing
def preprocess(images, S):
    """images: [t,H,W,3] RGB floats in [0,1] -> [t,3,S,S] normalized (reference-model s.2)."""
    x = images.permute(0, 3, 1, 2).to(torch.float32)
    h, w = x.shape[-2:]
    if (h, w) != (S, S):
        if h <= w:
            size = (S, int(S * w / h))
        else:
            size = (int(S * h / w), S)
        if size != (h, w):
            x = F.interpolate(x, size=size, mode="bicubic", align_corners=False, antialias=True)
    h, w = x.shape[-2:]
    top, left = int(round((h - S) / 2.0)), int(round((w - S) / 2.0))
    x = x[:, :, top:top + S, left:left + S]
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


# ---------------------------------------------------------------- DINOv2 backbone
class PatchEmbed(nn.Module):
    def __init__(self, P, D):
        super().__init__()
        self.proj = nn.Conv2d(3, D, P, stride=P)


class LayerScale(nn.Module):
    def __init__(self, D):
        super().__init__()
        self.gamma = nn.Parameter(torch.ones(D))


class ViTAttention(nn.Module):
    def __init__(self, D):
        super().__init__()
        self.heads = D // 64
        self.qkv = nn.Linear(D, 3 * D)
        self.proj = nn.Linear(D, D)

    def forward(self, x):
        B, N, D = x.shape
        h = self.heads
        q, k, v = self.qkv(x).reshape(B, N, 3, h, D // h).permute(2, 0, 3, 1, 4)
        a = torch.softmax((q @ k.transpose(-1, -2)) / math.sqrt(D // h), dim=-1)
        return self.proj((a @ v).transpose(1, 2).reshape(B, N, D))


class ViTMlp(nn.Module):
    def __init__(self, D, hidden):
        super().__init__()
        self.fc1 = nn.Linear(D, hidden)
        self.fc2 = nn.Linear(hidden, D)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class ViTBlock(nn.Module):
    def __init__(self, D, mlp_ratio):
        super().__init__()
        self.norm1 = nn.LayerNorm(D, eps=1e-6)
        self.attn = ViTAttention(D)
        self.ls1 = LayerScale(D)
        self.norm2 = nn.LayerNorm(D, eps=1e-6)
        self.mlp = ViTMlp(D, D * mlp_ratio)
        self.ls2 = LayerScale(D)

    def forward(self, x):
        x = x + self.ls1.gamma * self.attn(self.norm1(x))
        return x + self.ls2.gamma * self.mlp(self.norm2(x))


class DinoViT(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        D, M = a.vit_dim, a.pos_grid
        self.P, self.M = a.patch, M
        self.cls_token = nn.Parameter(torch.zeros(1, 1, D))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + M * M, D))
        self.mask_token = nn.Parameter(torch.zeros(1, D))  # stored, unused at inference
        self.patch_embed = PatchEmbed(a.patch, D)
        self.blocks = nn.ModuleList([ViTBlock(D, a.vit_mlp_ratio) for _ in range(a.vit_depth)])
        self.norm = nn.LayerNorm(D, eps=1e-6)

    def resized_pos_embed(self, g):
        if g == self.M:  # DINOv2 returns the table unchanged at its own size
            return self.pos_embed
        D = self.pos_embed.shape[-1]
        grid = self.pos_embed[:, 1:].reshape(1, self.M, self.M, D).permute(0, 3, 1, 2)
        s = (g + 0.1) / self.M
        grid = F.interpolate(grid, scale_factor=(s, s), mode="bicubic", align_corners=False)
        assert grid.shape[-2:] == (g, g)
        return torch.cat([self.pos_embed[:, :1], grid.permute(0, 2, 3, 1).reshape(1, g * g, D)], dim=1)

    def forward(self, x):
        """x [t,3,S,S] -> dict pos_embed [1+g*g,D], tokens [t,g*g,D] (after norm, no class token)."""
        g = x.shape[-1] // self.P
        t = self.patch_embed.proj(x).flatten(2).transpose(1, 2)
        pos = self.resized_pos_embed(g)
        t = torch.cat([self.cls_token.expand(t.shape[0], -1, -1), t], dim=1) + pos
        for blk in self.blocks:
            t = blk(t)
        return {"pos_embed": pos[0], "tokens": self.norm(t)[:, 1:]}


class BackboneOut(nn.Module):
    """conv3x3+BN+LeakyReLU x3 (D->hidden->d->d); identity (no parameters) when D == d."""

    def __init__(self, D, d, hidden):
        super().__init__()
        self.identity = D == d
        if not self.identity:
            self.out_conv = nn.Sequential(
                nn.Conv2d(D, hidden, 3, padding=1), nn.BatchNorm2d(hidden), nn.LeakyReLU(0.01),
                nn.Conv2d(hidden, d, 3, padding=1), nn.BatchNorm2d(d), nn.LeakyReLU(0.01),
                nn.Conv2d(d, d, 3, padding=1), nn.BatchNorm2d(d), nn.LeakyReLU(0.01))

    def forward(self, x):
        return x if self.identity else self.out_conv(x)


# ---------------------------------------------------------------- point field
class PositionalEncoding(nn.Module):
    def __init__(self, L):
        super().__init__()
        assert L % 6 == 0
        self.L = L

    def forward(self, q):
        freq = 2.0 ** torch.arange(self.L // 6, dtype=q.dtype, device=q.device)
        parts = []
        for c in range(3):
            ang = q[..., c:c + 1] * freq
            parts += [torch.sin(ang), torch.cos(ang)]
        return torch.cat(parts, dim=-1)


class SkipMLP(nn.Module):
    def __init__(self, n_in, n_out, layers, hidden):
        super().__init__()
        self.input_layer = nn.Linear(n_in, hidden)
        self.hidden_layers = nn.ModuleList(
            [nn.Sequential(nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.GELU()) for _ in range(layers)])
        self.output_layer = nn.Linear(hidden, n_out)

    def forward(self, x):
        x = F.gelu(self.input_layer(x))
        r = x
        for j, layer in enumerate(self.hidden_layers):
            x = layer(x)
            if j != 0 and j % 2 == 0:
                x = x + r
        return self.output_layer(x)


class NeuralField(nn.Module):
    def __init__(self, n_in, n_out, layers, hidden, pos_enc_length=0):
        super().__init__()
        self.posenc = PositionalEncoding(pos_enc_length) if pos_enc_length else None
        self.skip_mlp = SkipMLP(pos_enc_length or n_in, n_out, layers, hidden)

    def forward(self, q):
        return self.skip_mlp(self.posenc(q) if self.posenc is not None else q)


# ---------------------------------------------------------------- transformer layers
def self_layer(d, norm_first):
    return nn.TransformerEncoderLayer(d, 8, 4 * d, dropout=0.0, activation="gelu",
                                      batch_first=True, norm_first=norm_first)


def decoder_layer(d, norm_first):
    return nn.TransformerDecoderLayer(d, 8, 4 * d, dropout=0.0, activation="gelu",
                                      batch_first=True, norm_first=norm_first)


class CrossLayer(nn.Module):
    """x = norm2(x + MHA(x, m, m)); x = norm3(x + FF(x)) (pre-norm: norms on the sub-layer input,
    memory never normalized)."""

    def __init__(self, d, norm_first):
        super().__init__()
        self.multihead_attn = nn.MultiheadAttention(d, 8, dropout=0.0, batch_first=True)
        self.linear1 = nn.Linear(d, 4 * d)
        self.linear2 = nn.Linear(4 * d, d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)
        self.norm_first = norm_first

    def _mha(self, x, m):
        return self.multihead_attn(x, m, m, need_weights=False)[0]

    def _ff(self, x):
        return self.linear2(F.gelu(self.linear1(x)))

    def forward(self, x, m):
        if self.norm_first:
            x = x + self._mha(self.norm2(x), m)
            return x + self._ff(self.norm3(x))
        x = self.norm2(x + self._mha(x, m))
        return self.norm3(x + self._ff(x))


# ---------------------------------------------------------------- encoder (NeMO)
class CrossViewEncoder(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        d = a.d
        self.pixel_emb = nn.Parameter(torch.zeros(1, d, a.g, a.g))        # stored, unused
        self.cam_emb = nn.Parameter(torch.zeros(a.num_cam_emb, d, 1, 1))  # stored, unused
        self.transformers_cross = nn.ModuleList([CrossLayer(d, a.norm_first) for _ in range(a.encoder_layers)])
        self.transformers_self = nn.ModuleList([self_layer(d, a.norm_first) for _ in range(a.encoder_layers)])

    def forward(self, f):
        """f [t,g*g,d] -> [t*g*g,d]: view 0 is the anchor, the others view-major."""
        t, gg, d = f.shape
        A, O = f[:1], f[1:].reshape(1, (t - 1) * gg, d)
        for cross, sa in zip(self.transformers_cross, self.transformers_self):
            if t > 1:
                O = cross(O, A)
            X = sa(torch.cat([A, O], dim=1))
            A, O = X[:, :gg], X[:, gg:]
        return torch.cat([A, O], dim=1)[0]


class Lifting(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        d, nf = a.d, a.norm_first
        self.decoder_layer = nn.ModuleList([decoder_layer(d, nf) for _ in range(a.lifting_decoder_layers)])
        self.cross_attention_layer = nn.ModuleList([CrossLayer(d, nf) for _ in range(a.lifting_cross_attention_layers)])
        self.self_attention_layer = nn.ModuleList([self_layer(d, nf) for _ in range(a.lifting_self_attention_layers)])

    def forward(self, latent, memory, record=None):
        for name, layers in (("decoder_layer", self.decoder_layer),
                             ("cross_attention_layer", self.cross_attention_layer),
                             ("self_attention_layer", self.self_attention_layer)):
            for i, blk in enumerate(layers):
                latent = blk(latent) if name == "self_attention_layer" else blk(latent, memory)
                if record is not None:
                    record[f"lifting.{name}.{i}"] = latent[0]
        return latent


class NeMO(nn.Module):
    def __init__(self, a: Arch, point_encoder):
        super().__init__()
        self.cross_view_encoder = CrossViewEncoder(a)
        self.point_encoder = point_encoder  # the same module as Model.point_encoder
        self.lifting = Lifting(a)
        self.nudf = NeuralField(a.d, 1, a.udf_layers, a.udf_hidden)


# ---------------------------------------------------------------- DPT head
class ResUnit(nn.Module):
    def __init__(self, F_):
        super().__init__()
        self.conv1 = nn.Conv2d(F_, F_, 3, padding=1)
        self.conv2 = nn.Conv2d(F_, F_, 3, padding=1)

    def forward(self, x):
        return self.conv2(F.relu(self.conv1(F.relu(x)))) + x


class Fusion(nn.Module):
    def __init__(self, F_, with_skip):
        super().__init__()
        self.out_conv = nn.Conv2d(F_, F_, 1)
        if with_skip:
            self.resConfUnit1 = ResUnit(F_)
        self.resConfUnit2 = ResUnit(F_)

    def forward(self, p, s=None):
        if s is not None:
            p = p + self.resConfUnit1(s)
        p = F.interpolate(self.resConfUnit2(p), scale_factor=2, mode="bilinear", align_corners=True)
        return self.out_conv(p)


class Up2(nn.Module):
    def forward(self, x):
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)


class DPT(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        W, F_, C, P = a.d, a.dpt_features, a.out_channels, a.patch
        self.act_1_prescale = nn.Sequential(nn.Conv2d(W, W, 1), nn.ConvTranspose2d(W, W, 4, stride=4))
        self.act_2_prescale = nn.Sequential(nn.Conv2d(W, W, 1), nn.ConvTranspose2d(W, W, 2, stride=2))
        self.act_3_prescale = nn.Sequential(nn.Conv2d(W, W, 1))
        self.act_4_prescale = nn.Sequential(nn.Conv2d(W, W, 1), nn.Conv2d(W, W, 3, stride=2, padding=1))
        self.scratch = nn.Module()
        for k in range(1, 5):
            setattr(self.scratch, f"layer{k}_rn", nn.Conv2d(W, F_, 3, padding=1, bias=False))
        for k in range(1, 5):
            setattr(self.scratch, f"refinenet{k}", Fusion(F_, with_skip=k != 4))
        self.head = nn.Sequential(nn.Conv2d(F_, F_ // 2, 3, padding=1), Up2(),
                                  nn.Conv2d(F_ // 2, a.dpt_last_dim, 3, padding=1), nn.ReLU(),
                                  nn.Conv2d(a.dpt_last_dim, C, 1))
        self.patch_linear = nn.Linear(C * 16 * 16, C * P * P)
        self.C, self.P = C, P

    def forward(self, maps, rec):
        """maps: the first four kept token maps [b,W,g,g] -> raw [b,C,S,S]."""
        sc = self.scratch
        acts = [getattr(self, f"act_{k}_prescale")(maps[k - 1]) for k in range(1, 5)]
        rn = [getattr(sc, f"layer{k}_rn")(acts[k - 1]) for k in range(1, 5)]
        p4 = sc.refinenet4(rn[3])
        p3 = sc.refinenet3(p4, rn[2])
        p2 = sc.refinenet2(p3, rn[1])
        p1 = sc.refinenet1(p2, rn[0])
        head = self.head(p1)
        for k in range(1, 5):
            rec[f"dpt.act_{k}"] = acts[k - 1]
            rec[f"dpt.layer_{k}_rn"] = rn[k - 1]
        for k, p in ((1, p1), (2, p2), (3, p3), (4, p4)):
            rec[f"dpt.path_{k}"] = p
        rec["dpt.head"] = head
        b, C, H, _ = head.shape
        g = H // 16
        blocks = F.unfold(head, 16, stride=16).transpose(1, 2)           # [b, g*g, C*256]
        tiles = self.patch_linear(blocks).transpose(1, 2)                # [b, C*P*P, g*g]
        return F.fold(tiles, (g * self.P, g * self.P), self.P, stride=self.P)


class RegressionHead(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        self.dpt = DPT(a)


class DenseXYZPredictor(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        d, nf = a.d, a.norm_first
        self.decoder = nn.ModuleList([decoder_layer(d, nf) for _ in range(a.decoder_layers)])
        self.cross_attention = nn.ModuleList([CrossLayer(d, nf) for _ in range(a.cross_attention_layers)])
        self.self_attention = nn.ModuleList([self_layer(d, nf) for _ in range(a.self_attention_layers)])
        self.regression_head = RegressionHead(a)


def postprocess(raw, depth_mode, conf_mode):
    """raw [b,C,S,S] -> dict of channels-last outputs (reference-model s.7.4)."""
    f = raw.permute(0, 2, 3, 1)
    out = {}

    def conf(x):
        m, lo, hi = conf_mode
        if m == "tanh":
            return torch.clamp(lo + 0.5 * (1 + torch.tanh(x)), max=hi)
        if m == "exp":
            return lo + torch.clamp(torch.exp(x), max=hi - lo)
        if m == "sigmoid":
            return (hi - lo) * torch.sigmoid(x) + lo
        raise ValueError(f"bad conf mode {m}")

    m, lo, hi = depth_mode
    xyz = f[..., 0:3]
    bounded = not (lo == -INF and hi == INF)
    if m == "tanh":
        p = torch.tanh(xyz)
        out["pts3d"] = p.clamp(lo, hi) if bounded else p
    elif m == "linear":
        out["pts3d"] = xyz.clamp(lo, hi) if bounded else xyz
    elif m in ("square", "exp"):
        n = xyz.norm(dim=-1, keepdim=True)
        u = xyz / n.clamp(min=1e-8)
        out["pts3d"] = u * (n * n if m == "square" else torch.expm1(n))
    else:
        raise ValueError(f"bad depth mode {m}")
    C = f.shape[-1]
    if C >= 4:
        out["conf"] = conf(f[..., 3])
    if C >= 5:
        out["depth_scaled"] = torch.clamp(F.softplus(f[..., 4]), 0, 3)
    if C >= 6:
        out["depth_scaled_conf"] = conf(f[..., 5])
    if C >= 7:
        out["mask"] = torch.sigmoid(f[..., 6])
    if C >= 8:
        out["mask_full"] = torch.sigmoid(f[..., 7])
    return out


# ---------------------------------------------------------------- the model
class Model(nn.Module):
    def __init__(self, a: Arch):
        super().__init__()
        assert a.vit_dim % 64 == 0 and a.d % 8 == 0 and a.g % 2 == 0
        self.arch = a
        self.backbone = DinoViT(a)
        self.backbone_out = BackboneOut(a.vit_dim, a.d, a.backbone_out_hidden)
        self.point_encoder = NeuralField(3, a.d, a.point_layers, a.point_hidden, a.pos_enc_length)
        self.nemo = NeMO(a, self.point_encoder)
        self.dense_xyz_mapping = DenseXYZPredictor(a)

    def features(self, images, rec, prefix=""):
        """Raw images [t,H,W,3] -> backbone_out tokens [t,g*g,d]; records intermediates."""
        x = preprocess(images, self.arch.img_size)
        bb = self.backbone(x)
        t, gg, D = bb["tokens"].shape
        g = self.arch.g
        f = self.backbone_out(bb["tokens"].transpose(1, 2).reshape(t, D, g, g))
        f = f.flatten(2).transpose(1, 2)
        rec[prefix + "preprocessed"] = x.permute(0, 2, 3, 1)
        rec[prefix + "backbone.pos_embed"] = bb["pos_embed"]
        rec[prefix + "backbone.tokens"] = bb["tokens"]
        rec[prefix + "backbone_out"] = f
        return f

    def udf(self, q, memory, rec=None):
        """Points q [n,3], template tokens [t*g*g,d] -> (distances [n,1], features_3d [n,d])."""
        pe = self.point_encoder(q)
        if rec is not None:
            rec["point_encoder.output"] = pe
        feats = self.nemo.lifting(pe[None], memory[None], rec)[0]
        return 2.0 * (1.0 + torch.tanh(self.nemo.nudf(feats))), feats

    @torch.no_grad()
    def encode(self, images, sample_points):
        """images [t,H,W,3] raw, sample_points [n,3] -> dict of every stage (batch dims dropped)."""
        rec = {}
        f = self.features(images, rec)
        mem = self.nemo.cross_view_encoder(f)
        rec["cross_view.output"] = mem
        with torch.enable_grad():
            q = sample_points.detach().clone().requires_grad_(True)
            dist, feats = self.udf(q, mem, rec)
            (G,) = torch.autograd.grad(dist.sum(), q)
        ghat = G / G.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        surf = sample_points - dist.detach() * ghat
        rec.update({"features_3d": feats.detach(), "distances": dist.detach(), "gradients_raw": G,
                    "gradients": ghat, "surface_points": surf, "sample_points": sample_points})
        rec["features_3d_updated"] = rec["features_3d"] + self.point_encoder(surf)
        rec["point_encoder.output"] = rec["point_encoder.output"].detach()
        return {k: v.detach() for k, v in rec.items()}

    @torch.no_grad()
    def decode(self, images, nemo_features):
        """images [b,H,W,3] raw; nemo_features [n,d] (one NeMO for all) or [b,n,d]."""
        rec = {}
        T = self.features(images, rec)
        b = T.shape[0]
        m = nemo_features if nemo_features.dim() == 3 else nemo_features[None].expand(b, -1, -1)
        dx = self.dense_xyz_mapping
        kept = []
        for blk in dx.decoder:
            T = blk(T, m)
            kept.append(T)
        for ca, sa in zip(dx.cross_attention, dx.self_attention):
            T = ca(T, m)
            kept.append(T)
            T = sa(T)
            kept.append(T)
        g = self.arch.g
        for k, t in enumerate(kept):
            rec[f"tokens.{k}"] = t
        maps = [t.transpose(1, 2).reshape(b, -1, g, g) for t in kept[:4]]
        raw = dx.regression_head.dpt(maps, rec)
        for k in list(rec):
            if k.startswith("dpt."):
                rec[k] = rec[k].permute(0, 2, 3, 1)  # channels last, as the engine stores maps
        rec["dpt.raw"] = raw.permute(0, 2, 3, 1)
        rec.update(postprocess(raw, self.arch.depth_mode, self.arch.conf_mode))
        return rec

    def nemo_object(self, enc):
        """The saved NeMO dict (published NeMO.pt keys, batch dim dropped)."""
        return {k: enc[k] for k in ("surface_points", "features_3d", "features_3d_updated",
                                    "sample_points", "distances", "gradients")}


def key_shapes(model):
    return [(k, tuple(v.shape)) for k, v in model.state_dict().items()]
