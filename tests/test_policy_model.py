"""The LPAC network (``policy.model``, ``policy.graph_filter``) against dense formulas, and its
distributed execution (``policy.distributed``) against the centralised forward pass."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch
from torch_geometric.nn import TAGConv

from lpac_physics.comm.graph import Graph, disk_graph
from lpac_physics.policy.distributed import distributed_forward, message_floats
from lpac_physics.policy.graph_filter import edge_index_of, shift_operator
from lpac_physics.policy.lpac_controller import graph_tensors
from lpac_physics.policy.model import LPAC, LPACConfig

# A small architecture (fast) that still has every kind of layer.
SMALL = LPACConfig(map_size_px=12, cnn_channels=8, cnn_features=8, gnn_layers=2, gnn_width=16,
                   hops=2, mlp_hidden=(8,))  # fmt: skip


def graph_from_adjacency(a: np.ndarray) -> Graph:
    a = np.asarray(a, dtype=bool)
    assert (a == a.T).all() and not a.diagonal().any()
    ptr = np.concatenate([[0], np.cumsum(a.sum(axis=1))]).astype(np.int64)
    idx = np.concatenate([np.flatnonzero(row) for row in a]).astype(np.int64)
    return Graph(ptr, idx)


def path_graph(n: int) -> Graph:
    a = np.zeros((n, n), dtype=bool)
    for i in range(n - 1):
        a[i, i + 1] = a[i + 1, i] = True
    return graph_from_adjacency(a)


def dense_shift(graph: Graph) -> np.ndarray:
    """S = D^-1/2 A D^-1/2, rows and columns of isolated nodes zero."""
    a = graph.adjacency()
    d = a.sum(axis=1)
    inv = np.where(d > 0, 1.0 / np.sqrt(np.maximum(d, 1)), 0.0)
    return inv[:, None] * a * inv[None, :]


def randomise_batchnorm(model: torch.nn.Module, seed: int) -> None:
    """Non-trivial running statistics, so eval-mode BatchNorm is not the identity."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d | torch.nn.BatchNorm1d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)


def make_model(config: LPACConfig, seed: int = 0, dtype=torch.float32) -> LPAC:
    torch.manual_seed(seed)
    model = LPAC(config)
    randomise_batchnorm(model, seed)
    return model.to(dtype).eval()


def inputs(n: int, config: LPACConfig, seed: int, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    s = config.map_size_px
    return torch.rand(n, 4, s, s, generator=g, dtype=dtype), torch.rand(
        n, 2, generator=g, dtype=dtype
    )


def graph_edges(graph: Graph) -> tuple[torch.Tensor, torch.Tensor]:
    """(2, E) (src, dst) and S's weights, built here (not by ``edge_index_of``, which fails on
    edgeless graphs: see test_edge_index_of_an_edgeless_graph)."""
    pairs = graph.edges()
    edge_index = torch.tensor(np.stack([pairs[:, 1], pairs[:, 0]]), dtype=torch.int64)
    return edge_index, shift_operator(edge_index, graph.num_nodes)


def centralised(model: LPAC, maps, pos, graph: Graph) -> torch.Tensor:
    edge_index, edge_weight = graph_edges(graph)
    with torch.no_grad():
        return model(maps, pos, edge_index, edge_weight)


def expected_parameters(c: LPACConfig) -> int:
    """Parameter count from the architecture's definition, layer by layer."""
    k2 = c.cnn_kernel**2
    cnn, ch = 0, c.in_channels
    for _ in range(c.cnn_layers):
        cnn += ch * c.cnn_channels * k2 + c.cnn_channels + 2 * c.cnn_channels  # conv + BN affine
        ch = c.cnn_channels
    side = c.map_size_px - c.cnn_layers * (c.cnn_kernel - 1)
    cnn += ch * side * side * c.cnn_features + c.cnn_features
    widths = [c.gnn_input] + [c.gnn_width] * c.gnn_layers
    gnn = sum((c.hops + 1) * a * b + b for a, b in itertools.pairwise(widths))
    mlp, w = 0, c.gnn_width
    for h in (*c.mlp_hidden, 2):
        mlp += w * h + h
        w = h
    if c.head == "reference":  # BatchNorm (affine) after each hidden layer but the last
        mlp += sum(2 * h for h in c.mlp_hidden[:-1])
    return cnn + gnn + mlp


pytestmark = pytest.mark.usefixtures("single_threaded")


# --------------------------------------------------------------------------- parameters
def test_default_parameter_count():
    model = LPAC()
    n = model.num_parameters()
    print(f"LPAC default parameters: {n:,}")
    # the reference implementation's count; its head's BatchNorm holds 64 of them
    assert n == 1_806_210
    assert n == expected_parameters(LPACConfig())
    relu = LPACConfig(head="relu")
    assert LPAC(relu).num_parameters() == expected_parameters(relu) == 1_806_146


@pytest.mark.parametrize(
    "config",
    [
        LPACConfig(hops=1),
        LPACConfig(hops=2),
        LPACConfig(neighbour_maps=False),
        LPACConfig(positions=False),
        SMALL,
        dataclasses.replace(SMALL, head="relu", mlp_hidden=(8, 4)),
        dataclasses.replace(SMALL, mlp_hidden=(8, 6, 4)),
    ],
    ids=["K1", "K2", "no-neighbour-maps", "no-positions", "small", "relu-head", "3-hidden"],
)
def test_ablation_configs_build_forward_and_count(config: LPACConfig):
    model = make_model(config)
    assert model.num_parameters() == expected_parameters(config)
    n = 3
    maps, pos = inputs(n, config, seed=1)
    graph = path_graph(n)
    out = centralised(model, maps, pos, graph)
    assert out.shape == (n, 2) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    first = model.cnn.features[0]
    assert first.in_channels == (4 if config.neighbour_maps else 2)
    assert model.gnn[0].in_channels == config.cnn_features + (2 if config.positions else 0)
    assert all(layer.K == config.hops and not layer.normalize for layer in model.gnn)


def test_ablations_ignore_what_they_leave_out():
    maps, pos = inputs(4, SMALL, seed=2)
    graph = path_graph(4)
    no_nb = make_model(dataclasses.replace(SMALL, neighbour_maps=False))
    changed = maps.clone()
    changed[:, 2:] = torch.rand_like(changed[:, 2:])
    assert torch.equal(
        centralised(no_nb, maps, pos, graph), centralised(no_nb, changed, pos, graph)
    )
    no_pos = make_model(dataclasses.replace(SMALL, positions=False))
    assert torch.equal(
        centralised(no_pos, maps, pos, graph), centralised(no_pos, maps, pos + 0.3, graph)
    )
    full = make_model(SMALL)
    assert not torch.equal(
        centralised(full, maps, pos, graph), centralised(full, changed, pos, graph)
    )
    assert not torch.equal(
        centralised(full, maps, pos, graph), centralised(full, maps, pos + 0.3, graph)
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cnn_layers": 16},  # 16 unpadded 3x3 convolutions eat a 32 px map
        {"map_size_px": 6, "cnn_layers": 3},
        {"cnn_channels": 0},
        {"gnn_layers": 0},
        {"gnn_width": 0},
        {"cnn_features": 0},
        {"hops": -1},
        {"head": "gelu"},
        {"mlp_hidden": ()},
    ],
)
def test_invalid_configs_raise(kwargs: dict):
    with pytest.raises(ValueError):
        LPACConfig(**kwargs)


def test_config_dict_roundtrip_and_unknown_keys():
    c = LPACConfig(hops=2, positions=False, mlp_hidden=[16, 8])
    assert c.mlp_hidden == (16, 8)
    d = c.to_dict()
    assert d["mlp_hidden"] == [16, 8] and d["hops"] == 2
    assert LPACConfig.from_dict(d) == c
    with pytest.raises(ValueError, match="unknown LPAC architecture keys"):
        LPACConfig.from_dict({**d, "hopz": 3})


# --------------------------------------------------------------------------- graph filter
def test_shift_operator_equals_dense_normalised_adjacency_with_isolated_nodes():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 100, (15, 2))
    p[13] = [500.0, 500.0]  # isolated
    p[14] = [-500.0, 500.0]  # isolated
    graph = disk_graph(p, 35.0)
    assert graph.degrees()[13] == 0 and graph.degrees()[14] == 0 and graph.num_edges > 10
    edge_index = edge_index_of(graph.edges())
    w = shift_operator(edge_index, graph.num_nodes)
    s = np.zeros((graph.num_nodes, graph.num_nodes))
    s[edge_index[1].numpy(), edge_index[0].numpy()] = w.numpy()
    np.testing.assert_allclose(s, dense_shift(graph), rtol=1e-6)
    assert not s[13].any() and not s[:, 14].any()


def test_edge_index_of_is_source_then_destination():
    ei = edge_index_of(np.array([[0, 1], [1, 0], [1, 2], [2, 1]]))
    assert ei.dtype == torch.int64
    # (i, j) pairs: i receives from j, so src = j, dst = i
    assert ei.tolist() == [[1, 0, 2, 1], [0, 1, 1, 2]]


def test_edge_index_of_an_edgeless_graph():
    single = graph_from_adjacency(np.zeros((1, 1), dtype=bool))
    assert edge_index_of(single.edges()).shape == (2, 0)
    edge_index, edge_weight = graph_tensors(single)
    assert edge_index.shape == (2, 0) and edge_weight.shape == (0,)


@pytest.mark.parametrize("hops", [0, 1, 3])
def test_graph_filter_equals_dense_polynomial(hops: int):
    rng = np.random.default_rng(hops)
    p = rng.uniform(0, 50, (9, 2))
    p[8] = [400.0, 400.0]  # one isolated node
    graph = disk_graph(p, 25.0)
    edge_index, edge_weight = graph_edges(graph)
    torch.manual_seed(hops)
    layer = TAGConv(5, 7, K=hops, normalize=False).double()
    torch.nn.init.normal_(layer.bias)
    x = torch.from_numpy(rng.normal(size=(9, 5)))
    with torch.no_grad():
        got = layer(x, edge_index, edge_weight).numpy()
    s = dense_shift(graph)
    ref = np.zeros((9, 7))
    sk = np.eye(9)
    for k in range(hops + 1):
        h = layer.lins[k].weight.detach().numpy().T  # (F_in, F_out)
        ref += sk @ x.numpy() @ h
        sk = sk @ s
    ref += layer.bias.detach().numpy()
    np.testing.assert_allclose(got, ref, atol=1e-6)
    assert len(layer.lins) == hops + 1


def test_tagconvs_own_normalisation_is_the_same_shift_operator():
    """The reference runs TAGConv with its default gcn normalisation and no edge weights."""
    p = np.random.default_rng(5).uniform(0, 50, (10, 2))
    p[9] = [400.0, 400.0]  # isolated
    edge_index, edge_weight = graph_edges(disk_graph(p, 22.0))
    torch.manual_seed(5)
    ours = TAGConv(6, 4, K=3, normalize=False)
    theirs = TAGConv(6, 4, K=3)
    theirs.load_state_dict(ours.state_dict())
    x = torch.randn(10, 6)
    with torch.no_grad():
        torch.testing.assert_close(ours(x, edge_index, edge_weight), theirs(x, edge_index),
                                   atol=1e-6, rtol=1e-5)  # fmt: skip


# --------------------------------------------------------------------------- batching graphs
def test_batch_of_two_graphs_equals_separate_forwards():
    model = make_model(SMALL, seed=4)
    rng = np.random.default_rng(4)
    g1 = disk_graph(rng.uniform(0, 20, (6, 2)), 9.0)
    g2 = disk_graph(rng.uniform(0, 20, (4, 2)), 9.0)
    m1, p1 = inputs(6, SMALL, seed=5)
    m2, p2 = inputs(4, SMALL, seed=6)
    e1, w1 = graph_edges(g1)
    e2, w2 = graph_edges(g2)
    edge_index = torch.cat([e1, e2 + 6], dim=1)
    edge_weight = torch.cat([w1, w2])
    with torch.no_grad():
        joint = model(torch.cat([m1, m2]), torch.cat([p1, p2]), edge_index, edge_weight)
        sep = torch.cat([model(m1, p1, e1, w1), model(m2, p2, e2, w2)])
    torch.testing.assert_close(joint, sep, atol=1e-6, rtol=1e-5)
    # the graph matters: without edges the output differs
    with torch.no_grad():
        alone = model(torch.cat([m1, m2]), torch.cat([p1, p2]), edge_index[:, :0], edge_weight[:0])
    assert g1.num_edges > 0 and not torch.allclose(alone, joint, atol=1e-4)


# --------------------------------------------------------------------------- distributed
def connected_random_graph(n: int, seed: int) -> tuple[Graph, np.ndarray]:
    rng = np.random.default_rng(seed)
    while True:
        p = rng.uniform(0, 40, (n, 2))
        graph = disk_graph(p, 16.0)
        # connected: the shift operator's powers reach everyone
        reach = np.linalg.matrix_power(graph.adjacency() + np.eye(n), n) > 0
        if reach.all():
            return graph, p


def isolated_graph() -> Graph:
    a = np.zeros((7, 7), dtype=bool)
    for i, j in [(0, 1), (1, 2), (2, 0), (3, 4)]:
        a[i, j] = a[j, i] = True  # 5 and 6 are isolated
    return graph_from_adjacency(a)


def two_components() -> Graph:
    a = np.zeros((8, 8), dtype=bool)
    for i, j in [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (6, 7), (4, 7)]:
        a[i, j] = a[j, i] = True
    return graph_from_adjacency(a)


GRAPHS = {
    "connected-12": lambda: connected_random_graph(12, 7)[0],
    "isolated": isolated_graph,
    "single": lambda: graph_from_adjacency(np.zeros((1, 1), dtype=bool)),
    "two-components": two_components,
}


@pytest.fixture(scope="module")
def default_model() -> LPAC:
    return make_model(LPACConfig(), seed=8)


@pytest.mark.parametrize("name", list(GRAPHS))
def test_distributed_equals_centralised_float32(name: str, default_model: LPAC):
    graph = GRAPHS[name]()
    maps, pos = inputs(graph.num_nodes, LPACConfig(), seed=9)
    ref = centralised(default_model, maps, pos, graph)
    got, nodes = distributed_forward(default_model, maps, pos, graph)
    assert got.shape == (graph.num_nodes, 2)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=0)
    assert [n.floats_sent for n in nodes] == [message_floats(LPACConfig())] * graph.num_nodes


@pytest.mark.parametrize("name", list(GRAPHS))
def test_distributed_equals_centralised_float64(name: str):
    model = make_model(SMALL, seed=10, dtype=torch.float64)
    graph = GRAPHS[name]()
    maps, pos = inputs(graph.num_nodes, SMALL, seed=11, dtype=torch.float64)
    # shift_operator computes in float32 (1e-7 relative); give the centralised pass exact weights
    edge_index, _ = graph_edges(graph)
    d = torch.from_numpy(graph.degrees().astype(np.float64))
    weight = (d[edge_index[0]] * d[edge_index[1]]).rsqrt()
    with torch.no_grad():
        ref = model(maps, pos, edge_index, weight)
    got, _ = distributed_forward(model, maps, pos, graph)
    assert got.dtype == torch.float64
    torch.testing.assert_close(got, ref, atol=1e-12, rtol=0)


def test_message_size_of_default_config():
    c = LPACConfig()
    assert message_floats(c) == 3 * 34 + 12 * 256 == 3174


@pytest.mark.parametrize(
    "config",
    [SMALL, LPACConfig(hops=1), LPACConfig(hops=2, positions=False), LPACConfig(hops=0)],
    ids=["small", "K1", "K2-no-positions", "K0"],
)
def test_floats_sent_is_sum_over_layers_of_hops_times_input_width(config: LPACConfig):
    model = make_model(config, seed=12)
    widths = [layer.in_channels for layer in model.gnn]
    expected = sum(config.hops * w for w in widths)
    assert message_floats(config) == expected
    graph = isolated_graph()
    maps, pos = inputs(graph.num_nodes, config, seed=13)
    _, nodes = distributed_forward(model, maps, pos, graph)
    assert {n.floats_sent for n in nodes} == {expected}


def test_distributed_output_is_local():
    """Robot 0 of a path graph depends on robots up to L * K hops away and on no one further."""
    config = LPACConfig(map_size_px=12, cnn_channels=8, cnn_features=8, gnn_layers=2,
                        gnn_width=16, hops=1, mlp_hidden=(8,))  # fmt: skip  # reach L*K = 2
    model = make_model(config, seed=14)
    graph = path_graph(6)
    maps, pos = inputs(6, config, seed=15)
    base, _ = distributed_forward(model, maps, pos, graph)
    for far in (3, 4, 5):
        changed = maps.clone()
        changed[far] = torch.rand_like(changed[far])
        moved = pos.clone()
        moved[far] += 0.5
        out, _ = distributed_forward(model, changed, moved, graph)
        assert torch.equal(out[0], base[0]), f"robot 0 depends on robot {far}"
        assert not torch.allclose(out[far], base[far])
    changed = maps.clone()
    changed[2] = torch.rand_like(changed[2])  # 2 hops away: within reach
    out, _ = distributed_forward(model, changed, pos, graph)
    assert not torch.allclose(out[0], base[0], atol=1e-7)


def test_distributed_output_ignores_other_component(default_model: LPAC):
    graph = two_components()
    maps, pos = inputs(8, LPACConfig(), seed=16)
    base, _ = distributed_forward(default_model, maps, pos, graph)
    changed = maps.clone()
    changed[4:] = torch.rand_like(changed[4:])
    out, _ = distributed_forward(default_model, changed, pos, graph)
    assert torch.equal(out[:4], base[:4])
    assert not torch.allclose(out[4:], base[4:])


# --------------------------------------------------------------------------- inference copy
@pytest.mark.parametrize("dense_up_to", [256, 0], ids=["dense-S", "edge-list-S"])
def test_inference_model_equals_the_plain_model_in_float32(
    dense_up_to: int, monkeypatch: pytest.MonkeyPatch
):
    from lpac_physics.policy import inference
    from lpac_physics.policy.inference import InferenceModel

    monkeypatch.setattr(inference, "DENSE_SHIFT_MAX_NODES", dense_up_to)
    model = make_model(LPACConfig(), seed=17)
    graph = connected_random_graph(6, 3)[0]
    maps, pos = inputs(6, LPACConfig(), seed=18)
    ref = centralised(model, maps, pos, graph)
    fast = InferenceModel(model, bf16=False)
    edge_index, edge_weight = graph_edges(graph)
    got = fast(maps, pos, edge_index, edge_weight)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-4)
    # the original is left alone (BatchNorm folding works on a copy)
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    torch.testing.assert_close(centralised(model, maps, pos, graph), ref)


def test_inference_model_in_bfloat16_is_close():
    from lpac_physics.policy.inference import InferenceModel

    model = make_model(SMALL, seed=19)
    graph = path_graph(5)
    maps, pos = inputs(5, SMALL, seed=20)
    ref = centralised(model, maps, pos, graph)
    edge_index, edge_weight = graph_edges(graph)
    got = InferenceModel(model, bf16=True)(maps, pos, edge_index, edge_weight)
    assert got.dtype == torch.float32
    # bfloat16 keeps 8 bits of mantissa in the CNN: a few per cent of the output's scale
    assert (got - ref).abs().max() <= 0.05 * ref.abs().max() + 1e-3


@pytest.mark.parametrize("changes", [{}, {"head": "relu", "position_offset": 0.0},
                                     {"hops": 2, "gnn_width": 64, "mlp_hidden": (16,),
                                      "cnn_layers": 2, "neighbour_maps": False,
                                      "positions": False},
                                     {"mlp_hidden": (32, 16, 8), "map_size_px": 24}])  # fmt: skip
def test_the_parameter_count_from_the_architecture_is_the_networks(changes: dict):
    config = LPACConfig(**changes)
    assert config.parameter_count == sum(p.numel() for p in LPAC(config).parameters())


def test_a_network_too_big_to_run_is_refused_before_it_is_allocated():
    with pytest.raises(ValueError, match=r"parameters, more than 100,000,000"):
        LPACConfig(gnn_width=200_000)
