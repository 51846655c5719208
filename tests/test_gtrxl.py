import pytest
import torch as th

from sb3_ald.gtrxl import GTrXL, GTrXLMemory

INPUT_DIM = 5
D_MODEL = 32
N_LAYERS = 2


def make_model(
    mem_len: int = 16,
    gate_bias: float = 2.0,
    seed: int = 0,
    sliding_window: bool = False,
    input_conv: int = 1,
) -> GTrXL:
    th.manual_seed(seed)
    model = GTrXL(
        INPUT_DIM,
        d_model=D_MODEL,
        n_layers=N_LAYERS,
        n_heads=4,
        head_dim=8,
        mem_len=mem_len,
        gate_bias=gate_bias,
        sliding_window=sliding_window,
        input_conv=input_conv,
    )
    return model.double()


#: Each invariant holds with and without the input convolution (which reads 2 steps back here).
CONVS = pytest.mark.parametrize("input_conv", [1, 3])


def random_memory(model: GTrXL, batch_size: int) -> GTrXLMemory:
    """A memory full of valid, non-trivial states, as if mid-episode."""
    memory = model.initial_memory(batch_size)
    return GTrXLMemory(th.randn_like(memory.states), th.ones_like(memory.valid))


def inputs(seg_len: int, batch_size: int) -> th.Tensor:
    return th.randn(seg_len, batch_size, INPUT_DIM, dtype=th.float64)


def no_starts(seg_len: int, batch_size: int) -> th.Tensor:
    return th.zeros(seg_len, batch_size)


def reference_forward(model: GTrXL, x: th.Tensor, memory: th.Tensor) -> th.Tensor:
    """Per-(query, key) loop version of Transformer-XL attention for one column, all of it one episode."""
    n_mem, d_model = memory.shape[1], model.d_model
    freq = th.tensor([10000.0 ** (-2 * (i // 2) / d_model) for i in range(d_model)], dtype=th.float64)
    is_sin = th.arange(d_model) % 2 == 0

    def sinusoid(distance: int) -> th.Tensor:
        angle = distance * freq
        # The model lays out [sin..., cos...] rather than interleaved: same features, permuted.
        return th.cat((angle.sin()[is_sin], angle.cos()[~is_sin]))

    hidden = model.input_proj(x)
    for block, layer_memory in zip(model.layers, memory, strict=True):
        keys_in = block.attn_norm(th.cat((layer_memory, hidden)))
        heads, dim = block.n_heads, block.head_dim
        k, v = block.kv_proj(keys_in).view(-1, 2, heads, dim).unbind(1)
        outputs = []
        for t in range(len(hidden)):
            q = block.q_proj(keys_in[n_mem + t]).view(heads, dim)
            scores = th.stack(
                [
                    ((q + block.u) * k[j]).sum(-1)
                    + ((q + block.v) * block.r_proj(sinusoid(n_mem + t - j)).view(heads, dim)).sum(-1)
                    for j in range(n_mem + t + 1)
                ]
            )
            weights = (scores * dim**-0.5).softmax(dim=0)
            outputs.append(block.out_proj((weights[:, :, None] * v[: n_mem + t + 1]).sum(0).flatten()))
        hidden = block.attn_gate(hidden, th.relu(th.stack(outputs)))
        hidden = block.mlp_gate(hidden, th.relu(block.mlp(block.mlp_norm(hidden))))
    return hidden


@th.no_grad()
def test_matches_reference_relative_attention():
    model = make_model(mem_len=3)
    for block in model.layers:
        block.u.normal_()
        block.v.normal_()
    x, memory = inputs(4, 1), random_memory(model, 1)
    out, _ = model(x, memory, no_starts(4, 1))
    expected = reference_forward(model, x[:, 0], memory.states[:, :, 0])
    th.testing.assert_close(out[:, 0], expected, rtol=0, atol=1e-10)


@CONVS
@th.no_grad()
def test_causality(input_conv: int):
    model = make_model(input_conv=input_conv)
    x, memory, starts = inputs(12, 3), random_memory(model, 3), no_starts(12, 3)
    starts[8, 1] = 1.0
    out, _ = model(x, memory, starts)
    x2 = x.clone()
    x2[6] += 1.0
    out2, _ = model(x2, memory, starts)
    assert th.equal(out[:6], out2[:6])
    assert not th.allclose(out[6:8], out2[6:8])


@CONVS
@th.no_grad()
def test_episode_isolation_within_segment(input_conv: int):
    model = make_model(input_conv=input_conv)
    x, memory, starts = inputs(12, 3), random_memory(model, 3), no_starts(12, 3)
    starts[5] = 1.0
    out, _ = model(x, memory, starts)
    x2 = x.clone()
    x2[:5] = th.randn(5, 3, INPUT_DIM, dtype=th.float64)
    out2, _ = model(x2, random_memory(model, 3), starts)
    th.testing.assert_close(out[5:], out2[5:], rtol=0, atol=1e-12)
    assert not th.allclose(out[:5], out2[:5])


@CONVS
@th.no_grad()
def test_episode_start_at_first_step_ignores_memory(input_conv: int):
    model = make_model(input_conv=input_conv)
    x, starts = inputs(4, 2), no_starts(4, 2)
    starts[0] = 1.0
    out_fresh, _ = model(x, model.initial_memory(2), starts)
    out_mem, _ = model(x, random_memory(model, 2), starts)
    th.testing.assert_close(out_fresh, out_mem, rtol=0, atol=1e-12)


@CONVS
@th.no_grad()
def test_episode_isolation_across_segments(input_conv: int):
    model = make_model(input_conv=input_conv)
    x1, starts1 = inputs(8, 2), no_starts(8, 2)
    starts1[3] = 1.0
    x2, starts2 = inputs(6, 2), no_starts(6, 2)

    _, memory = model(x1, random_memory(model, 2), starts1)
    assert memory.valid[-5:].all() and not memory.valid[:-5].any()
    out, _ = model(x2, memory, starts2)

    x1_changed = x1.clone()
    x1_changed[:3] += 1.0
    _, memory_changed = model(x1_changed, random_memory(model, 2), starts1)
    out_changed, _ = model(x2, memory_changed, starts2)
    th.testing.assert_close(out, out_changed, rtol=0, atol=1e-12)


@CONVS
@pytest.mark.parametrize("warm", [False, True])
@th.no_grad()
def test_chunking(warm: bool, input_conv: int):
    model = make_model(mem_len=50, input_conv=input_conv)
    batch_size = 3
    memory = model.initial_memory(batch_size)
    if warm:
        # Leaves 10 valid memory slots per column: every key any query needs stays within mem_len.
        warm_starts = no_starts(40, batch_size)
        warm_starts[30] = 1.0
        warm_starts[12, 0] = 1.0
        _, memory = model(inputs(40, batch_size), memory, warm_starts)
    x, starts = inputs(40, batch_size), no_starts(40, batch_size)
    starts[7, 0] = starts[20, 0] = starts[25, 1] = starts[33, 0] = 1.0

    out_full, memory_full = model(x, memory, starts)

    outs, memory_halves = [], memory
    for chunk in (slice(0, 20), slice(20, 40)):
        out, memory_halves = model(x[chunk], memory_halves, starts[chunk])
        outs.append(out)
    out_halves = th.cat(outs)

    outs, memory_steps = [], memory
    for t in range(40):
        out, memory_steps = model(x[t : t + 1], memory_steps, starts[t : t + 1])
        outs.append(out)
    out_steps = th.cat(outs)

    th.testing.assert_close(out_halves, out_full, rtol=0, atol=1e-10)
    th.testing.assert_close(out_steps, out_full, rtol=0, atol=1e-10)
    for chunked in (memory_halves, memory_steps):
        th.testing.assert_close(chunked.states, memory_full.states, rtol=0, atol=1e-10)
        assert th.equal(chunked.valid, memory_full.valid)


@th.no_grad()
def test_chunking_float32():
    model = make_model(mem_len=20).float()
    x, starts = inputs(20, 2).float(), no_starts(20, 2)
    starts[9, 1] = 1.0
    out_full, _ = model(x, model.initial_memory(2), starts)
    out_a, memory = model(x[:10], model.initial_memory(2), starts[:10])
    out_b, _ = model(x[10:], memory, starts[10:])
    th.testing.assert_close(th.cat((out_a, out_b)), out_full, rtol=0, atol=1e-5)


@CONVS
@th.no_grad()
def test_batch_independence(input_conv: int):
    model = make_model(input_conv=input_conv)
    x, memory, starts = inputs(10, 3), random_memory(model, 3), no_starts(10, 3)
    starts[4, 0] = 1.0
    out, new_memory = model(x, memory, starts)

    x2, states2, valid2, starts2 = x.clone(), memory.states.clone(), memory.valid.clone(), starts.clone()
    x2[:, 1] += 1.0
    states2[:, :, 1] += 1.0
    valid2[:3, 1] = False
    starts2[6, 1] = 1.0
    out2, new_memory2 = model(x2, GTrXLMemory(states2, valid2), starts2)

    others = [0, 2]
    th.testing.assert_close(out2[:, others], out[:, others], rtol=0, atol=1e-12)
    th.testing.assert_close(new_memory2.select(others).states, new_memory.select(others).states)
    assert not th.allclose(out2[:, 1], out[:, 1])


@th.no_grad()
def test_select_matches_batch_columns():
    model = make_model()
    x, memory, starts = inputs(6, 4), random_memory(model, 4), no_starts(6, 4)
    memory.valid[:5, 2] = False
    out, _ = model(x, memory, starts)
    idx = th.tensor([2, 0])
    out_sub, _ = model(x[:, idx], memory.select(idx), starts[:, idx])
    th.testing.assert_close(out_sub, out[:, idx], rtol=0, atol=1e-12)
    assert memory.select(3).states.shape == (N_LAYERS, 16, 1, D_MODEL)
    assert memory.to("cpu").valid.dtype == th.bool


@CONVS
def test_gradients_reach_every_parameter(input_conv: int):
    model = make_model(input_conv=input_conv)
    x, memory, starts = inputs(6, 2), random_memory(model, 2), no_starts(6, 2)
    starts[3, 0] = 1.0
    out, _ = model(x, memory, starts)
    (out * th.randn_like(out)).sum().backward()
    for name, param in model.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name


@CONVS
def test_no_nan_when_every_step_starts_an_episode(input_conv: int):
    model = make_model(input_conv=input_conv)
    x = inputs(5, 2).requires_grad_()
    starts = th.ones(5, 2, dtype=th.bool)
    memory = model.initial_memory(2)
    for _ in range(2):
        out, memory = model(x, memory, starts)
        assert th.isfinite(out).all()
        assert not memory.valid[:-1].any() and memory.valid[-1].all()
    out.sum().backward()
    assert th.isfinite(x.grad).all()
    assert all(th.isfinite(p.grad).all() for p in model.parameters())


@th.no_grad()
def test_gates_start_near_identity():
    def relative_layer_change(gate_bias: float) -> float:
        model = make_model(gate_bias=gate_bias)
        changes = []
        hooks = [
            layer.register_forward_hook(
                lambda _, args, out: changes.append((out - args[0]).norm() / args[0].norm())
            )
            for layer in model.layers
        ]
        model(inputs(10, 4), model.initial_memory(4), no_starts(10, 4))
        for hook in hooks:
            hook.remove()
        return max(changes).item()

    near_identity = relative_layer_change(2.0)
    assert near_identity < 0.5
    assert near_identity < relative_layer_change(0.0)


def test_memory_is_detached_and_not_in_state_dict():
    model = make_model()
    x = inputs(4, 2).requires_grad_()
    _, memory = model(x, model.initial_memory(2), no_starts(4, 2))
    assert not memory.states.requires_grad
    assert memory.states.grad_fn is None
    assert set(model.state_dict()) == {name for name, _ in model.named_parameters()}


@th.no_grad()
def test_segment_longer_than_memory():
    model = make_model(mem_len=4)
    starts = no_starts(10, 2)
    starts[8, 1] = 1.0
    out, memory = model(inputs(10, 2), model.initial_memory(2), starts)
    assert out.shape == (10, 2, D_MODEL)
    assert memory.states.shape == (N_LAYERS, 4, 2, D_MODEL)
    assert memory.valid[:, 0].all() and memory.valid.tolist() == [[True, False]] * 2 + [[True, True]] * 2
    out, _ = model(inputs(10, 2), memory, no_starts(10, 2))
    assert th.isfinite(out).all()


@th.no_grad()
def test_zero_memory_length():
    model = make_model(mem_len=0)
    x, starts = inputs(6, 2), no_starts(6, 2)
    _, memory = model(x[:3], model.initial_memory(2), starts[:3])
    assert memory.states.shape == (N_LAYERS, 0, 2, D_MODEL)
    out_next, _ = model(x[3:], memory, starts[3:])
    out_fresh, _ = model(x[3:], model.initial_memory(2), starts[3:])
    th.testing.assert_close(out_next, out_fresh, rtol=0, atol=0)


@pytest.mark.parametrize(
    "name, kwargs",
    [
        ("input_dim", dict(input_dim=0)),
        ("d_model", dict(d_model=0)),
        ("n_layers", dict(n_layers=0)),
        ("n_heads", dict(n_heads=0)),
        ("head_dim", dict(head_dim=0)),
        ("mem_len", dict(mem_len=-1)),
        ("mlp_dim", dict(mlp_dim=0)),
        ("input_conv", dict(input_conv=0)),
        ("input_conv", dict(input_conv=4, mem_len=2)),
    ],
)
def test_invalid_arguments(name: str, kwargs: dict):
    kwargs = {"input_dim": INPUT_DIM, **kwargs}
    with pytest.raises(ValueError, match=name):
        GTrXL(**kwargs)


def stepped_and_chunked(model: GTrXL, x: th.Tensor, starts: th.Tensor, chunk: int) -> tuple[th.Tensor, ...]:
    """The same steps one at a time (acting) and in segments of ``chunk`` (training), from one memory."""
    memory, steps = random_memory(model, x.shape[1]), []
    state = memory
    for t in range(x.shape[0]):
        out, state = model(x[t : t + 1], state, starts[t : t + 1])
        steps.append(out)
    state, chunks = memory, []
    for t in range(0, x.shape[0], chunk):
        out, state = model(x[t : t + chunk], state, starts[t : t + chunk])
        chunks.append(out)
    return th.cat(steps), th.cat(chunks)


@th.no_grad()
@pytest.mark.parametrize("mem_len", [0, 3])
def test_sliding_window_makes_segments_the_function_that_acts(mem_len):
    x, starts = inputs(11, 3), no_starts(11, 3)
    starts[6, 1] = 1.0
    windowed = make_model(mem_len=mem_len, sliding_window=True)
    for chunk in (4, 11):
        stepped, chunked = stepped_and_chunked(windowed, x, starts, chunk)
        th.testing.assert_close(chunked, stepped)
    # Transformer-XL's own attention lets a segment's later steps see further back than acting does:
    # from a full memory only the segment's first step has the keys it has when acting.
    stepped, chunked = stepped_and_chunked(make_model(mem_len=mem_len), x, starts, 11)
    th.testing.assert_close(chunked[:1], stepped[:1])
    assert (chunked - stepped).abs().max() > 1e-3


@th.no_grad()
def test_sliding_window_with_input_conv_is_the_function_that_acts():
    x, starts = inputs(11, 3), no_starts(11, 3)
    starts[6, 1] = starts[7, 2] = 1.0
    model = make_model(mem_len=3, sliding_window=True, input_conv=3)
    for chunk in (1, 4, 11):
        stepped, chunked = stepped_and_chunked(model, x, starts, chunk)
        th.testing.assert_close(chunked, stepped)


@th.no_grad()
def test_input_conv_against_hand_computed_sums():
    """The first layer's input at step t is e_t + w_1 * e_(t-1) + w_2 * e_(t-2) over the steps of t's
    episode, e being the input projection, and the steps before the segment come from the memory."""
    model = make_model(mem_len=4, input_conv=3)
    seen = []
    model.layers[0].register_forward_hook(lambda _, args, out: seen.append(args[0]))
    x1, x2 = inputs(3, 2), inputs(4, 2)
    starts1, starts2 = no_starts(3, 2), no_starts(4, 2)
    starts1[0] = 1.0
    starts2[2, 1] = 1.0  # column 1: a new episode at the segment's third step
    _, memory = model(x1, model.initial_memory(2), starts1)
    model(x2, memory, starts2)

    e = model.input_proj(th.cat((x1, x2)))  # [7, 2, D]: steps 0-2 in the first segment, 3-6 in the second
    w1, w2 = model.conv_weight
    expected = th.stack(
        [
            th.stack([e[3, 0] + w1 * e[2, 0] + w2 * e[1, 0], e[3, 1] + w1 * e[2, 1] + w2 * e[1, 1]], dim=0),
            th.stack([e[4, 0] + w1 * e[3, 0] + w2 * e[2, 0], e[4, 1] + w1 * e[3, 1] + w2 * e[2, 1]], dim=0),
            th.stack([e[5, 0] + w1 * e[4, 0] + w2 * e[3, 0], e[5, 1]], dim=0),
            th.stack([e[6, 0] + w1 * e[5, 0] + w2 * e[4, 0], e[6, 1] + w1 * e[5, 1]], dim=0),
        ]
    )
    th.testing.assert_close(seen[1], expected, rtol=0, atol=1e-12)
    first = th.stack([e[0], e[1] + w1 * e[0], e[2] + w1 * e[1] + w2 * e[0]])  # nothing before the start
    th.testing.assert_close(seen[0], first, rtol=0, atol=1e-12)


@th.no_grad()
def test_input_conv_keeps_the_embedded_inputs_first_in_memory():
    model = make_model(input_conv=3)
    x = inputs(6, 2)
    _, memory = model(x, model.initial_memory(2), no_starts(6, 2))
    assert memory.states.shape == (N_LAYERS + 1, 16, 2, D_MODEL)
    th.testing.assert_close(memory.states[0, -6:], model.input_proj(x), rtol=0, atol=0)
    assert "conv_weight" in model.state_dict()
