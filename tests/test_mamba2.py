"""Tests of the SSD scan and the Mamba-2 block (pie_agent/model/ssd.py, mamba2.py)."""
from __future__ import annotations

import pytest
import torch

from pie_agent.model.mamba2 import Mamba2, RMSNormGated, cuda_kernel
from pie_agent.model.ssd import segsum, ssd_chunked, ssd_recurrent


def _ssd_inputs(b, L, h, p, g, n, dtype, seed=0, with_state=True):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(b, L, h, p, generator=gen, dtype=dtype)
    dt = torch.rand(b, L, h, generator=gen, dtype=dtype) * 0.3 + 0.01
    A = -(torch.rand(h, generator=gen, dtype=dtype) * 3 + 0.2)
    B = torch.randn(b, L, g, n, generator=gen, dtype=dtype)
    C = torch.randn(b, L, g, n, generator=gen, dtype=dtype)
    D = torch.randn(h, generator=gen, dtype=dtype)
    S0 = torch.randn(b, h, p, n, generator=gen, dtype=dtype) if with_state else None
    return x, dt, A, B, C, D, S0


def _rel(a, b):
    return ((a - b).norm() / b.norm()).item()


# (batch, length, heads, headdim, groups, dstate, chunk): lengths multiple and not multiple of the chunk
SSD_CASES = [
    (2, 64, 4, 8, 1, 16, 16),
    (1, 70, 4, 8, 2, 16, 16),
    (3, 5, 2, 4, 1, 8, 16),
    (2, 100, 6, 8, 3, 4, 32),
    (1, 33, 1, 16, 1, 8, 8),
    (1, 320, 8, 64, 1, 128, 64),  # BDM-sized: 256 image + 64 LiDAR tokens, library-default widths
]


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-5), (torch.float32, 1e-3)])
@pytest.mark.parametrize("case", SSD_CASES)
def test_chunked_ssd_equals_recurrence(case, dtype, tol):
    b, L, h, p, g, n, Q = case
    x, dt, A, B, C, D, S0 = _ssd_inputs(b, L, h, p, g, n, dtype)
    y_c, s_c = ssd_chunked(x, dt, A, B, C, Q, D=D, initial_states=S0, return_final_states=True)
    y_r, s_r = ssd_recurrent(x, dt, A, B, C, D=D, initial_states=S0, return_final_states=True)
    assert y_c.shape == (b, L, h, p) and s_c.shape == (b, h, p, n)
    assert _rel(y_c, y_r) < tol
    assert _rel(s_c, s_r) < tol


def test_chunked_ssd_gradients_equal_recurrence_gradients():
    inputs = [t.requires_grad_() for t in _ssd_inputs(2, 37, 4, 4, 2, 6, torch.float64)]
    grads = []
    for fn in (lambda *a: ssd_chunked(*a[:5], 8, D=a[5], initial_states=a[6], return_final_states=True),
               lambda *a: ssd_recurrent(*a[:5], D=a[5], initial_states=a[6], return_final_states=True)):
        y, final = fn(*inputs)
        grads.append(torch.autograd.grad(y.sin().sum() + final.square().sum(), inputs))
    for name, g_c, g_r in zip("x dt A B C D S0".split(), *grads):
        assert _rel(g_c, g_r) < 1e-10, name


def test_empty_sequence_returns_initial_state():
    x, dt, A, B, C, D, S0 = _ssd_inputs(2, 0, 2, 4, 1, 3, torch.float32)
    y, final = ssd_chunked(x, dt, A, B, C, 8, D=D, initial_states=S0, return_final_states=True)
    assert y.shape == (2, 0, 2, 4) and torch.equal(final, S0)


def test_recurrence_matches_explicit_matrix_form():
    """Eq. (1)/(3): y_t = sum_s C_t^T (prod_{k=s+1..t} a_k) B_s dt_s x_s + D x_t, built naively."""
    b, L, h, p, g, n = 1, 9, 2, 3, 1, 4
    x, dt, A, B, C, D, _ = _ssd_inputs(b, L, h, p, g, n, torch.float64, seed=3, with_state=False)
    y = ssd_recurrent(x, dt, A, B, C, D=D)
    expected = torch.zeros_like(y)
    for hd in range(h):
        for t in range(L):
            for s in range(t + 1):
                decay = torch.exp(A[hd] * dt[0, s + 1:t + 1, hd].sum())
                expected[0, t, hd] += (C[0, t, 0] @ B[0, s, 0]) * decay * dt[0, s, hd] * x[0, s, hd]
            expected[0, t, hd] += D[hd] * x[0, t, hd]
    assert _rel(y, expected) < 1e-12


def test_segsum_definition():
    a = torch.tensor([0.5, -1.0, 2.0, 0.25], dtype=torch.float64)
    s = segsum(a)
    for i in range(4):
        for j in range(4):
            if j > i:
                assert s[i, j] == float("-inf")
            else:
                assert s[i, j].item() == pytest.approx(a[j + 1:i + 1].sum().item())


def test_ssd_rejects_bad_shapes():
    x, dt, A, B, C, D, _ = _ssd_inputs(1, 8, 4, 2, 1, 3, torch.float32)
    with pytest.raises(ValueError, match="ngroups"):
        ssd_chunked(x, dt, A, B.expand(1, 8, 3, 3), C.expand(1, 8, 3, 3), 4)
    with pytest.raises(ValueError, match="dt must be"):
        ssd_chunked(x, dt[:, :4], A, B, C, 4)


def _small_mamba(dtype=torch.float64, **kw):
    torch.manual_seed(0)
    cfg = dict(d_state=16, headdim=16, chunk_size=8, backend="torch")
    cfg.update(kw)
    return Mamba2(32, **cfg).to(dtype)


def test_state_dict_names_and_shapes_match_mamba_ssm():
    d_model, N, E, H, G = 64, 128, 128, 2, 1  # defaults: expand 2, headdim 64, d_conv 4
    m = Mamba2(d_model)
    conv_dim = E + 2 * G * N
    expected = {
        "in_proj.weight": (2 * E + 2 * G * N + H, d_model),
        "conv1d.weight": (conv_dim, 1, 4),
        "conv1d.bias": (conv_dim,),
        "dt_bias": (H,),
        "A_log": (H,),
        "D": (H,),
        "norm.weight": (E,),
        "out_proj.weight": (d_model, E),
    }
    assert {k: tuple(v.shape) for k, v in m.state_dict().items()} == expected
    # mamba_ssm's initialisation: softplus(dt_bias) in [1e-3, 0.1], A = exp(A_log) in [1, 16], D = 1
    dt = torch.nn.functional.softplus(m.dt_bias)
    assert torch.all(dt >= 1e-3 - 1e-7) and torch.all(dt <= 0.1 + 1e-6)
    assert torch.all(m.A_log.exp() >= 1) and torch.all(m.A_log.exp() <= 16)
    assert torch.all(m.D == 1)
    assert m.chunk_size == 64 and m.ngroups == 1


def test_mamba2_reference_path_by_hand():
    """Forward equals an independent composition: split [z,x,B,C,dt] -> causal conv -> SiLU -> SSD -> gated norm."""
    m = _small_mamba(ngroups=2)
    u = torch.randn(2, 13, 32, dtype=torch.float64)
    E, GN, H = m.d_inner, m.ngroups * m.d_state, m.nheads
    zxbcdt = u @ m.in_proj.weight.T
    z, xbc, dt = zxbcdt[..., :E], zxbcdt[..., E:2 * E + 2 * GN], zxbcdt[..., 2 * E + 2 * GN:]
    w = m.conv1d.weight[:, 0]  # (conv_dim, d_conv)
    padded = torch.nn.functional.pad(xbc, (0, 0, 3, 0))
    conv = sum(padded[:, k:k + 13] * w[:, k] for k in range(4)) + m.conv1d.bias
    xbc = torch.nn.functional.silu(conv)
    x, B, C = xbc[..., :E], xbc[..., E:E + GN], xbc[..., E + GN:]
    dt = torch.nn.functional.softplus(dt + m.dt_bias)
    y = ssd_recurrent(x.reshape(2, 13, H, 16), dt, -m.A_log.exp(), B.reshape(2, 13, 2, 16),
                      C.reshape(2, 13, 2, 16), D=m.D).reshape(2, 13, E)
    gated = (y * torch.nn.functional.silu(z)).reshape(2, 13, 2, E // 2)  # RMS over each group of E/G
    normed = (gated / gated.square().mean(-1, keepdim=True).add(1e-5).sqrt()).reshape(2, 13, E) * m.norm.weight
    expected = normed @ m.out_proj.weight.T
    assert _rel(m(u), expected) < 1e-10


def test_rmsnorm_gated_orders():
    norm = RMSNormGated(8, norm_before_gate=False).double()
    x, z = torch.randn(3, 8, dtype=torch.float64), torch.randn(3, 8, dtype=torch.float64)
    g = x * torch.nn.functional.silu(z)
    assert torch.allclose(norm(x, z), g / g.square().mean(-1, keepdim=True).add(1e-5).sqrt())
    norm.norm_before_gate = True
    assert torch.allclose(norm(x, z), x / x.square().mean(-1, keepdim=True).add(1e-5).sqrt() *
                          torch.nn.functional.silu(z))


def test_gradients_reach_every_parameter():
    m = _small_mamba(torch.float32, ngroups=2)
    u = torch.randn(2, 19, 32, requires_grad=True)
    m(u).square().sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name
    assert u.grad is not None and u.grad.abs().sum() > 0


@pytest.mark.parametrize("ngroups", [1, 2])
def test_step_decoding_equals_forward(ngroups):
    m = _small_mamba(ngroups=ngroups)
    u = torch.randn(2, 21, 32, dtype=torch.float64)
    full = m(u)
    conv_state, ssm_state = m.allocate_inference_cache(2)
    stepped = torch.cat([m.step(u[:, t:t + 1], conv_state, ssm_state)[0] for t in range(21)], dim=1)
    assert _rel(stepped, full) < 1e-10
    for prefill in (2, 10):  # prefill shorter and longer than d_conv, then decode the rest
        out, (conv_state, ssm_state) = m(u[:, :prefill], return_final_states=True)
        assert _rel(out, full[:, :prefill]) < 1e-10
        rest = torch.cat([m.step(u[:, t:t + 1], conv_state, ssm_state)[0] for t in range(prefill, 21)], dim=1)
        assert _rel(rest, full[:, prefill:]) < 1e-10


def test_causality():
    m = _small_mamba()
    u = torch.randn(1, 30, 32, dtype=torch.float64)
    t = 17
    v = u.clone()
    v[:, t + 1:] = torch.randn(1, 30 - t - 1, 32, dtype=torch.float64)
    y_u, y_v = m(u), m(v)
    assert torch.allclose(y_u[:, :t + 1], y_v[:, :t + 1], atol=1e-12, rtol=0)
    assert not torch.allclose(y_u[:, t + 1:], y_v[:, t + 1:])


def test_invalid_config_and_input():
    with pytest.raises(ValueError, match="headdim"):
        Mamba2(48, headdim=64)
    with pytest.raises(ValueError, match="backend"):
        Mamba2(64, backend="triton")
    with pytest.raises(ValueError, match="expected input"):
        Mamba2(64)(torch.randn(2, 5, 32))
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="backend='cuda'"):
            Mamba2(64, backend="cuda")(torch.randn(1, 4, 64))


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available() or cuda_kernel() is None, reason="needs CUDA and mamba_ssm")
def test_cuda_backend_matches_torch_backend():
    torch.manual_seed(0)
    m = Mamba2(128, d_state=64, headdim=32, chunk_size=64, backend="cuda").cuda()
    u = torch.randn(2, 200, 128, device="cuda")
    y_cuda = m(u)
    m.backend = "torch"
    assert _rel(y_cuda, m(u)) < 5e-3  # Triton kernels may use TF32 matmuls
    from mamba_ssm import Mamba2 as RefMamba2  # the library's own module loads our state dict

    ref = RefMamba2(128, d_state=64, headdim=32, chunk_size=64).cuda()
    ref.load_state_dict(m.state_dict())
    assert _rel(ref(u), y_cuda) < 5e-3


# --- fast paths of the CPU speed-up (single chunk, no final state, folded heads, shifted-tap conv) ---

@pytest.mark.parametrize("L,Q,g", [(5, 16, 1), (16, 16, 2), (40, 16, 1), (37, 8, 2)])
@pytest.mark.parametrize("with_state", [False, True])
def test_chunked_ssd_without_final_state_equals_recurrence(L, Q, g, with_state):
    """return_final_states=False skips the last chunk's state (and, for one chunk from zero, all state
    passing); the outputs must still be the recurrence's."""
    x, dt, A, B, C, D, S0 = _ssd_inputs(2, L, 4, 8, g, 6, torch.float64, with_state=with_state)
    y = ssd_chunked(x, dt, A, B, C, Q, D=D, initial_states=S0)
    y_full, _ = ssd_chunked(x, dt, A, B, C, Q, D=D, initial_states=S0, return_final_states=True)
    y_ref = ssd_recurrent(x, dt, A, B, C, D=D, initial_states=S0)
    assert _rel(y, y_ref) < 1e-10 and _rel(y_full, y_ref) < 1e-10


def test_chunked_ssd_is_causal_with_fast_decay():
    """Exact zeros above the diagonal: fast-decaying heads (decays far below float32 range) still give a
    causal, finite scan."""
    x, dt, A, B, C, D, _ = _ssd_inputs(1, 50, 4, 8, 1, 6, torch.float32, with_state=False)
    A = A * 200  # exp(dt * A) underflows to 0 within a few steps
    y = ssd_chunked(x, dt, A, B, C, 16, D=D)
    x2 = x.clone()
    x2[:, 30:] = 1e3
    y2 = ssd_chunked(x2, dt, A, B, C, 16, D=D)
    assert torch.isfinite(y).all() and torch.equal(y[:, :30], y2[:, :30])
    assert _rel(y, ssd_recurrent(x, dt, A, B, C, D=D)) < 1e-5


@pytest.mark.parametrize("conv_bias", [True, False])
def test_causal_conv_equals_conv1d_module(conv_bias):
    m = _small_mamba(conv_bias=conv_bias)
    xbc = torch.randn(2, 11, m.conv_dim, dtype=torch.float64)
    expected = m.conv1d(xbc.transpose(1, 2))[..., :11].transpose(1, 2)  # nn.Conv1d, padding d_conv-1
    assert _rel(m._causal_conv(xbc), expected) < 1e-12
    short = xbc[:, :2]  # shorter than the kernel
    assert _rel(m._causal_conv(short), m.conv1d(short.transpose(1, 2))[..., :2].transpose(1, 2)) < 1e-12


@pytest.mark.parametrize("ngroups", [1, 2])
def test_forward_same_with_and_without_final_states(ngroups):
    m = _small_mamba(ngroups=ngroups)
    u = torch.randn(2, 27, 32, dtype=torch.float64)
    out, (conv_state, ssm_state) = m(u, return_final_states=True)
    assert torch.allclose(m(u), out, atol=1e-12, rtol=0)
    assert ssm_state.shape == (2, m.nheads, m.headdim, m.d_state)


def test_rmsnorm_gated_single_group_equals_formula_float32():
    """The one-group case may take torch's fused rms_norm; it must match the written-out formula."""
    norm = RMSNormGated(64)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 1.5)
    x, z = torch.randn(3, 5, 64), torch.randn(3, 5, 64)
    g = x * torch.nn.functional.silu(z)
    expected = g * torch.rsqrt(g.square().mean(-1, keepdim=True) + 1e-5) * norm.weight
    assert torch.allclose(norm(x, z), expected, atol=1e-6, rtol=1e-5)

