"""Gumbel Social Transformer (GST) trajectory predictor, batched over scenes and pedestrians:
the network. Its inputs and decoded predictions are `crowdrl.predict.gst_data`, its training
losses `crowdrl.predict.gst_loss`, its weight files `crowdrl.predict.gst_io`, the env's
predictor over it `crowdrl.predict.gst_predictor`.

A from-scratch torch port of the network CrowdNav++ ships (``tedhuang96/gst`` as configured by
``gst_updated``): spatial transformer over pedestrians per time step, LSTM over time, bivariate
Gaussian head, recursive decoding. Spec: ``shared/reference/gst.md``. Only ``edge_heads = 0`` (full
connectivity, the shipped checkpoints) is supported; then the Gumbel edge selector does not exist
and the temperature ``tau`` / ``hard`` arguments have no effect (kept for API parity).

Shapes are batch-first: ``B`` scenes (envs), ``M`` observed steps, ``N`` pedestrians, ``K``
predicted steps. Displacements are metres per step (0.25 s); positions are world-frame metres.

Attention is computed by hand (softmax, then the 0/1 mask multiplies, then renormalisation with
+1e-10, exactly as the reference; a fully masked row gives 0). ``scaled_dot_product_attention``
is not used: its masked softmax drops the 1e-10 term, so it is not the same function.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["GST", "GSTConfig", "head_to_params", "masked_attention", "sample_displacement"]

ATTN_EPS = 1e-10  # renormalisation epsilon of the reference's multiplicative attention mask
CHECKPOINT_FORMAT = "crowdrl.gst/1"
MOTION_DIM = 2
OUTPUT_DIM = 5  # mu_x, mu_y, sigma_x, sigma_y, rho
SCORE_BUDGET = 1 << 22  # attention scores per spatial call (CPU cache); only affects speed
LSTM_FUSED_MIN_ROWS = 1024  # from here nn.LSTM's fused kernel beats lstm_cell (CPU timing)


@dataclass(frozen=True)
class GSTConfig:
    """Hyper-parameters of the GST network (defaults: the shipped CrowdNav++ checkpoints)."""

    d_model: int = 64
    n_heads: int = 8
    d_ff: int = 128
    dropout: float = 0.1
    lstm_hidden: int = 64
    obs_len: int = 5
    pred_len: int = 5
    edge_heads: int = 0
    n_layers: int = 1

    def __post_init__(self) -> None:
        if self.edge_heads != 0:
            raise ValueError(
                f"GSTConfig.edge_heads={self.edge_heads}: only edge_heads=0 (full connectivity, "
                "as in the shipped checkpoints) is implemented; the Gumbel edge selector is not."
            )
        sizes = ("d_model", "n_heads", "d_ff", "lstm_hidden", "obs_len", "pred_len", "n_layers")
        for name in sizes:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"GSTConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} is not divisible by n_heads={self.n_heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


# --------------------------------------------------------------------------------------------
# network
# --------------------------------------------------------------------------------------------
def _dropout(x: Tensor, p: float, training: bool) -> Tensor:
    """Dropout that costs nothing in eval mode (no module call, no copy)."""
    return F.dropout(x, p, training=True) if training and p > 0.0 else x


def masked_attention(q: Tensor, k: Tensor, v: Tensor, adj: Tensor, p_drop: float = 0.0,
                     training: bool = False) -> Tensor:
    """Reference attention: ``w = softmax(q k^T) * adj; w /= sum_j w + 1e-10; out = w v``.

    q, k, v: [S, H, N, hd] (q already scaled); adj: [S, N, N] 0/1 (row target, column neighbour).
    The mask multiplies *after* the softmax, so a fully masked row gives exactly 0 (not NaN).
    Without autograd the same formula runs in place, with the normaliser applied after ``w v``.
    """
    w = torch.softmax(q @ k.transpose(-1, -2), dim=-1)
    if (training and p_drop > 0.0) or (torch.is_grad_enabled() and w.requires_grad):
        w = w * adj.unsqueeze(1)
        w = w / (w.sum(dim=-1, keepdim=True) + ATTN_EPS)
        return _dropout(w, p_drop, training) @ v
    w.mul_(adj.unsqueeze(1))
    den = w.sum(dim=-1, keepdim=True).add_(ATTN_EPS)
    return (w @ v).div_(den)


def active_rows(mask: Tensor, pack: bool | None = None) -> tuple[Tensor, bool]:
    """Flat indices of the rows the network computes and whether they are packed: the True ones
    of ``mask`` [R] when packing (default on CPU, where skipping absent pedestrians halves the
    work), else all rows (accelerators: no data-dependent shapes, no host sync). Packed rows
    need no masking multiplications (their mask is 1)."""
    if pack is None:
        pack = mask.device.type == "cpu"
    if pack:
        return mask.nonzero().squeeze(-1), True
    return torch.arange(mask.shape[0], device=mask.device), False


def _masked(x: Tensor, col: Tensor | None) -> Tensor:
    """``x * col`` (a [R, 1] 0/1 row mask), or ``x`` when there is no mask to apply."""
    return x if col is None else x * col


class MaskedSelfAttention(nn.Module):
    """Multi-head self-attention with packed in-projection and multiplicative 0/1 masking.

    Parameter names and init follow ``nn.MultiheadAttention`` (``in_proj_weight`` Xavier-uniform,
    biases 0), as in the reference ``VanillaMultiheadAttention``.
    """

    def __init__(self, d_model: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x: Tensor, rows: Tensor, s: int, n: int, adj: Tensor) -> Tensor:
        """x: [R, D] features of the flat rows ``rows`` of S scenes x N pedestrians, adj:
        [S, N, N] -> [R, D]. Absent rows enter as zero keys, which ``adj`` masks anyway."""
        d = x.shape[-1]
        hd = d // self.n_heads
        qkv = x.new_zeros(s * n, 3 * d).index_copy_(
            0, rows, F.linear(x, self.in_proj_weight, self.in_proj_bias))
        q, k, v = qkv.view(s, n, 3, self.n_heads, hd).permute(2, 0, 3, 1, 4).unbind(0)
        out = masked_attention(q * hd**-0.5, k, v, adj, self.dropout, self.training)
        return self.out_proj(out.transpose(1, 2).reshape(s * n, d).index_select(0, rows))


class NodeEncoderLayer(nn.Module):
    """Pre-LN transformer layer over the pedestrians of one time slice (gst.md §2.1, steps 2-5)."""

    def __init__(self, cfg: GSTConfig) -> None:
        super().__init__()
        self.p = cfg.dropout
        self.self_attn = MaskedSelfAttention(cfg.d_model, cfg.n_heads, cfg.dropout)
        self.norm_node = nn.LayerNorm(cfg.d_model)  # LN a: before attention
        self.norm1_node = nn.LayerNorm(cfg.d_model)  # LN b: before the feed-forward
        self.linear1 = nn.Linear(cfg.d_model, cfg.d_ff)
        self.linear2 = nn.Linear(cfg.d_ff, cfg.d_model)

    def forward(self, x: Tensor, rows: Tensor, s: int, n: int, adj: Tensor,
                row_valid: Tensor | None) -> Tensor:
        """x: [R, D] (rows of S x N); adj: [S, N, N]; row_valid: [R, 1] float (the row attends
        to anyone; None: all do). Rows that are not valid are garbage."""
        h = _masked(self.norm_node(x), row_valid)  # the residual starts from the normalised h
        h = h + _dropout(self.self_attn(h, rows, s, n, adj), self.p, self.training)
        f = _dropout(F.relu(self.linear1(self.norm1_node(h))), self.p, self.training)
        return h + _dropout(self.linear2(f), self.p, self.training)


def row_valid_mask(adj: Tensor) -> Tensor:
    """[S, N, N] 0/1 attention -> [S, N, 1] float: the target attends to at least one node."""
    return (adj.sum(-1, keepdim=True) > 0).to(adj.dtype)


class GumbelSocialTransformer(nn.Module):
    """Spatial block for ``edge_heads = 0``: node embedding + node encoder layers."""

    def __init__(self, cfg: GSTConfig) -> None:
        super().__init__()
        self.node_embedding = nn.Linear(MOTION_DIM, cfg.d_model)
        self.node_encoder_layers = nn.ModuleList(NodeEncoderLayer(cfg) for _ in range(cfg.n_layers))

    def forward(self, v: Tensor, rows: Tensor, s: int, n: int, adj: Tensor,
                row_valid: Tensor | None) -> Tensor:
        """v: [R, 2] displacements of the flat rows ``rows`` of S scenes x N pedestrians, adj:
        [S, N, N] 0/1, row_valid: [R, 1] (reference: ``adj.sum(-1) > 0``; None: all valid) ->
        [R, D].

        Rows left out must neither be attended (``adj`` column 0) nor be needed as outputs.
        """
        x = self.node_embedding(v)
        for layer in self.node_encoder_layers:
            x = layer(x, rows, s, n, adj, row_valid)
        return x


def head_to_params(raw: Tensor) -> Tensor:
    """Raw head output [..., 5] -> (mu_x, mu_y, sigma_x = e^., sigma_y = e^., rho = tanh .)."""
    return torch.cat((raw[..., :2], raw[..., 2:4].exp(), raw[..., 4:5].tanh()), dim=-1)


def sample_displacement(params: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Reparameterised sample of the bivariate Gaussian ``params`` [..., 5] -> [..., 2]."""
    z = torch.randn(params.shape[:-1] + (2,), generator=generator, device=params.device,
                    dtype=params.dtype)
    sx, sy, rho = params[..., 2:3], params[..., 3:4], params[..., 4:5]
    dx = sx * z[..., :1]
    dy = rho * sy * z[..., :1] + (1.0 - rho * rho).sqrt() * sy * z[..., 1:]
    return params[..., :2] + torch.cat((dx, dy), dim=-1)


class GST(nn.Module):
    """GST network (spatial transformer -> "faster_lstm" -> Gaussian head, recursive decoding).

    Parameter names equal the reference state dict (gst.md §7), so the shipped weights load with
    ``load_state_dict``. Train mode enables the 0.1 dropouts; eval mode is deterministic (for
    ``sampling=False``).
    """

    def __init__(self, config: GSTConfig | None = None) -> None:
        super().__init__()
        self.config = config or GSTConfig()
        cfg = self.config
        self.gumbel_social_transformer = GumbelSocialTransformer(cfg)
        self.lstm = nn.LSTM(cfg.d_model, cfg.lstm_hidden, num_layers=1)
        self.hidden2pos = nn.Linear(cfg.lstm_hidden, OUTPUT_DIM)
        self.pack_rows: bool | None = None  # see active_rows (None: pack on CPU)
        # "auto": the native C++ kernel (crowdrl.predict.gst_native) for the calls it supports
        # (CPU float32/float64, eval mode, grad disabled, sampling=False, att_mask=None) when it
        # builds, else torch; "torch": always torch; "native": the kernel or an error; None: the
        # process default ("torch" with CROWDRL_GST_NATIVE=0, else "auto"; crowdrl._native)
        self.backend: str | None = None

    def forward(
        self,
        disp: Tensor,
        rel: Tensor,
        att_mask: Tensor | None = None,
        pred_mask: Tensor | None = None,
        *,
        sampling: bool = False,
        tau: float = 1.0,
        hard: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Predict K steps of per-step displacement distributions.

        Args:
            disp: [B, M, N, 2] observed displacements ``p_t - p_{t-1}`` (``d_0 = 0``); values
                where ``rel`` is 0 are ignored (0 recommended; NaN/inf are not allowed).
            rel: [B, M, N] bool/0-1, displacement valid.
            att_mask: [B, M, N, N] 0/1 attention (row target i, column neighbour j); default
                ``rel_i * rel_j``.
            pred_mask: [B, N] which pedestrians to predict; default ``rel[:, -1]``.
            sampling: feed back a Gaussian sample instead of the mean (CrowdNav++: False).
            tau, hard: Gumbel-softmax temperature / straight-through flag. Inert for
                ``edge_heads = 0`` (no edge selector); accepted for API parity.
            generator: RNG for ``sampling=True``.

        Returns:
            params [B, N, K, 5] = (mu_x, mu_y, sigma_x, sigma_y, rho) of each step's displacement
            (pedestrians outside ``pred_mask`` get the head of a zero LSTM state), and
            pred_mask [B, N] bool.

        Inference calls go to the native kernel as ``self.backend`` says (see ``__init__``).
        """
        del tau, hard  # edge_heads == 0: no Gumbel edge sampling
        cfg = self.config
        b, m, n, _ = disp.shape
        if m != cfg.obs_len:
            raise ValueError(f"GST expects obs_len={cfg.obs_len} observed steps, got {m}")
        if self._use_native(disp, sampling, att_mask):
            from crowdrl.predict.gst_native import native_params

            relb = rel.bool()
            pmb = relb[:, -1] if pred_mask is None else pred_mask > 0
            return native_params(self, disp, relb, pmb), pmb
        dtype = disp.dtype
        relf = rel.to(dtype)
        pm = relf[:, -1] if pred_mask is None else (pred_mask > 0).to(dtype)
        if b * n == 0:
            return disp.new_zeros(b, n, cfg.pred_len, OUTPUT_DIM), pm > 0

        xs = self._encode_observed(disp, relf, att_mask)  # [M, B*N, D], invalid steps 0
        pm_flat = pm.reshape(b * n)
        rows, packed = active_rows(pm_flat > 0, self.pack_rows)  # the decoded pedestrians
        pm_col = None if packed else pm_flat.unsqueeze(-1)  # [R, 1] (packed rows: all 1)
        _, (h, c) = self.lstm(xs.index_select(1, rows))
        h, c = _masked(h[0], pm_col), _masked(c[0], pm_col)  # only pred_mask rows are decoded

        # recursive decoding over the predicted steps (shared spatial weights, fixed mask)
        adj_pred = pm.unsqueeze(-1) * pm.unsqueeze(-2)
        raws = [self.hidden2pos(h)]
        for _ in range(1, cfg.pred_len):
            last = raws[-1]
            x = sample_displacement(head_to_params(last), generator) if sampling else last[:, :2]
            e = self.gumbel_social_transformer(_masked(x, pm_col), rows, b, n, adj_pred, pm_col)
            h_new, c_new = self._lstm_step(e, h, c)
            h, c = _masked(h_new, pm_col), _masked(c_new, pm_col)  # others stay 0 (no update)
            raws.append(self.hidden2pos(h))
        # pedestrians not decoded get the head of a zero LSTM state (the output bias)
        raw = self.hidden2pos.bias.expand(b * n, cfg.pred_len, OUTPUT_DIM).index_copy(
            0, rows, torch.stack(raws, dim=1))
        return head_to_params(raw.view(b, n, cfg.pred_len, OUTPUT_DIM)), pm > 0

    def _use_native(self, disp: Tensor, sampling: bool, att_mask: Tensor | None) -> bool:
        """Whether this forward call runs on the native kernel (``self.backend``)."""
        from crowdrl._native import check_backend
        from crowdrl.predict import gst_native  # lazy: builds the extension on first use

        backend = getattr(self, "backend", None)
        check_backend(backend, "GST backend")
        backend = gst_native.EXT.default_backend() if backend is None else backend
        if backend == "torch":
            return False

        reason = gst_native.unsupported_reason(self, disp, sampling=sampling, att_mask=att_mask)
        if reason is None and gst_native.native_available():
            return True
        if backend == "native":
            raise RuntimeError(
                f"GST backend='native': {reason or ''}"
                f"{'' if reason else 'extension unavailable: ' + str(gst_native.native_error)}")
        return False

    def _encode_observed(self, disp: Tensor, relf: Tensor, att_mask: Tensor | None) -> Tensor:
        """Spatial block on every observed step -> LSTM input [M, B*N, D] (0 where rel = 0).

        Time-major, so the output needs no transpose. Only pedestrians present at a step (valid,
        attending or attended) are computed. On CPU, steps are batched into calls of at most
        ``SCORE_BUDGET`` attention scores, which keeps the [S, H, N, N] scores cache-sized.
        """
        b, m, n, _ = disp.shape
        rel_t = relf.transpose(0, 1).contiguous()  # [M, B, N]
        disp_t = disp.transpose(0, 1)
        att_t = None if att_mask is None else att_mask.to(disp.dtype).transpose(0, 1)
        step = m  # accelerators: one call
        if disp.device.type == "cpu":
            step = max(1, min(m, SCORE_BUDGET // (b * self.config.n_heads * n * n)))
        out = []
        for t0 in range(0, m, step):
            r = rel_t[t0:t0 + step]
            s = r.shape[0] * b
            if att_t is None:  # att = rel_i rel_j includes i = j, so row validity = rel
                adj = (r.unsqueeze(-1) * r.unsqueeze(-2)).reshape(s, n, n)
                valid, present = r.reshape(s * n, 1), r.reshape(s * n) > 0
            else:
                adj = att_t[t0:t0 + step].reshape(s, n, n)
                valid = row_valid_mask(adj).reshape(s * n, 1)
                present = (r.reshape(s * n) > 0) | (adj.sum(-1) > 0).reshape(s * n) | (
                    adj.sum(-2) > 0).reshape(s * n)
            rows, packed = active_rows(present, self.pack_rows)
            if att_t is None and packed:  # the packed rows are exactly the valid ones
                valid = None
            v = disp_t[t0:t0 + step].reshape(s * n, MOTION_DIM).index_select(0, rows)
            feats = self.gumbel_social_transformer(
                v, rows, s, n, adj, None if valid is None else valid.index_select(0, rows))
            out.append(feats.new_zeros(s * n, feats.shape[-1]).index_copy_(0, rows, feats))
        xs = out[0] if len(out) == 1 else torch.cat(out)
        return xs.view(m, b * n, -1) * rel_t.view(m, b * n, 1)

    def _lstm_step(self, x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        """One step of ``self.lstm``: fused sequence kernel for big batches, else ``lstm_cell``."""
        lstm = self.lstm
        if x.shape[0] >= LSTM_FUSED_MIN_ROWS:
            _, (h, c) = lstm(x.unsqueeze(0), (h.unsqueeze(0), c.unsqueeze(0)))
            return h[0], c[0]
        return torch.lstm_cell(x, (h, c), lstm.weight_ih_l0, lstm.weight_hh_l0,
                               lstm.bias_ih_l0, lstm.bias_hh_l0)
