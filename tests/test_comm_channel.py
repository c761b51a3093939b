"""The imperfect channel (``comm.channel``) and the controllers that talk over it: D-CVT's
positions and LPAC's per-hop messages (``policy.distributed.ChannelForward``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_controllers import small, small_world
from test_policy_model import SMALL, make_model

from lpac_physics.comm.channel import Channel, ChannelParams, Inbox, MessageLog
from lpac_physics.comm.graph import Graph, disk_graph
from lpac_physics.config import ConfigError, Scenario
from lpac_physics.coverage.voronoi import local_voronoi_cells
from lpac_physics.policy.distributed import POSITION_FLOATS, ChannelForward, message_layout
from lpac_physics.policy.inference import InferenceModel
from lpac_physics.policy.lpac_controller import graph_tensors
from lpac_physics.sensing.masks import RunMasks
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import run_controller
from lpac_physics.world.field import ImportanceField


def complete_graph(n: int) -> Graph:
    return Graph.from_adjacency(np.ones((n, n)))


def channel(n: int = 4, floats: int = 2, seed: int = 0, **params) -> Channel:
    return Channel(ChannelParams(**params), n, floats, np.random.default_rng(seed))


# ------------------------------------------------------------------ the channel on its own
@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({"packet_loss": 1.2}, "packet_loss = 1.2"),
        ({"packet_loss": -0.1}, "packet_loss = -0.1"),
        ({"loss_model": "markov"}, "loss_model = 'markov'"),
        ({"latency_steps": -1}, "latency_steps = -1"),
        ({"bandwidth_floats": -5}, "bandwidth_floats = -5"),
        ({"burst_length_steps": 0.5}, "burst_length_steps = 0.5"),
        ({"latency_steps": 12, "timeout_steps": 10}, "timeout_steps = 10 is below"),
        ({"loss_model": "gilbert-elliott", "packet_loss": 0.9}, "at least 9 steps"),
    ],
)
def test_bad_channel_parameters_name_the_field(params, words):
    with pytest.raises(ValueError, match=words):
        ChannelParams(**params)


def test_bad_comm_keys_in_a_scenario_name_the_key():
    with pytest.raises(ConfigError, match=r"comm.timeout_steps = 2 is below comm.latency_steps"):
        Scenario().replace(**{"comm.latency_steps": 3, "comm.timeout_steps": 2})
    with pytest.raises(ConfigError, match=r"comm.packet_loss = 2.0 is out of range"):
        Scenario().replace(**{"comm.packet_loss": 2.0})
    with pytest.raises(ConfigError, match=r"burst_length_steps has no effect"):
        Scenario().replace(**{"comm.burst_length_steps": 2.0})


def test_a_lossless_channel_hands_over_nothing_and_counts_every_message():
    ch = channel(5, floats=7)
    g = disk_graph(np.array([[0.0, 0], [1, 0], [2, 0], [9, 9], [20, 20]]), 1.5)
    for step in range(3):
        assert ch.exchange(step, g) is None
    assert ch.counts.messages_sent == 3 * len(g.idx) == 12
    assert ch.counts.floats_sent == 3 * 7 * 3  # three robots have a neighbour
    assert ch.counts.messages_dropped == 0


def test_bernoulli_losses_happen_at_the_asked_rate_on_every_link():
    ch = channel(6, packet_loss=0.3, seed=1)
    g = complete_graph(6)
    fresh = np.zeros((6, 6))
    steps = 2000
    for step in range(steps):
        inbox = ch.exchange(step, g)
        assert inbox is not None
        now = inbox.age_steps == 0
        fresh[inbox.receivers[now], inbox.senders[now]] += 1
    rate = ch.counts.messages_dropped / ch.counts.messages_sent
    assert ch.counts.messages_sent == steps * 30
    assert abs(rate - 0.3) < 5 * np.sqrt(0.3 * 0.7 / (steps * 30))
    per_link = 1 - fresh[~np.eye(6, dtype=bool)] / steps  # each of the 30 directed links
    assert np.all(np.abs(per_link - 0.3) < 5 * np.sqrt(0.21 / steps))


def test_gilbert_elliott_keeps_the_loss_rate_and_loses_in_bursts():
    ch = channel(2, packet_loss=0.25, loss_model="gilbert-elliott", burst_length_steps=5.0,
                 seed=2)  # fmt: skip
    g = complete_graph(2)
    lost_1_from_0 = []
    for step in range(20000):
        inbox = ch.exchange(step, g)
        assert inbox is not None
        row = inbox.heard.neighbours(1)
        fresh = len(row) == 1 and inbox.sent_step[inbox.heard.ptr[1]] == step
        lost_1_from_0.append(not fresh)
    lost = np.array(lost_1_from_0)
    assert abs(lost.mean() - 0.25) < 0.03
    starts = np.flatnonzero(np.diff(lost.astype(int)) == 1)
    assert abs(lost.sum() / len(starts) - 5.0) < 0.6  # mean burst length


def test_latency_delays_every_message_and_leaves_the_first_steps_alone():
    ch = channel(3, latency_steps=2)
    g = complete_graph(3)
    for step in range(6):
        inbox = ch.exchange(step, g)
        assert inbox is not None
        if step < 2:
            assert len(inbox.heard.idx) == 0
        else:
            assert np.array_equal(inbox.heard.idx, g.idx)
            assert np.all(inbox.sent_step == step - 2)


def test_a_message_longer_than_the_bandwidth_takes_several_steps():
    ch = channel(2, floats=10, bandwidth_floats=4)  # 3 steps a message
    g = complete_graph(2)
    sent = []
    for step in range(12):
        inbox = ch.exchange(step, g)
        assert inbox is not None
        sent.append(int(inbox.sent_step[0]) if len(inbox.sent_step) else None)
    assert sent == [None, None, 0, 0, 0, 3, 3, 3, 6, 6, 6, 9]
    assert ch.counts.floats_sent == 4 * 10 * 2  # started at 0, 3, 6, 9 by both robots


def test_a_sender_not_heard_for_longer_than_the_timeout_drops_out():
    ch = channel(2, packet_loss=1.0, timeout_steps=3)
    g = complete_graph(2)
    ch._held[:] = 0  # losses are certain: as if both held each other's message of step 0
    ages = []
    for step in range(1, 6):
        inbox = ch.exchange(step, g)
        assert inbox is not None
        ages.append(inbox.age_steps.tolist())
    assert ages == [[1, 1], [2, 2], [3, 3], [], []]


def test_a_bandwidth_too_small_for_the_timeout_is_refused_with_the_keys():
    s = small(**{"comm.bandwidth_floats": 1, "comm.timeout_steps": 0})
    field, starts = small_world(s)
    with pytest.raises(ConfigError, match=r"comm.bandwidth_floats = 1.*comm.timeout_steps"):
        run_controller(make_controller("decentralized-cvt", s, field), s, field, starts, 3)


def test_the_message_log_refuses_a_message_it_no_longer_keeps():
    inbox = Inbox(5, complete_graph(2), np.array([1, 5]), max_age_steps=4)
    log = MessageLog.for_inbox(inbox, 2, 3)
    for step in range(6):
        log.write(step, np.full((2, 3), float(step)))
    assert log.read(inbox).tolist() == [[1.0] * 3, [5.0] * 3]
    too_old = Inbox(5, complete_graph(2), np.array([0, 5]), max_age_steps=4)
    with pytest.raises(ValueError, match="keeps 5 steps"):
        log.read(too_old)


# ------------------------------------------------------------------ D-CVT over the channel
def test_local_cells_use_where_each_robot_believes_its_neighbours_are():
    rng = np.random.default_rng(3)
    field = ImportanceField(rng.random((40, 30)), 1.0)
    p = rng.uniform(0, 30, (5, 2))
    g = complete_graph(5)
    masks = RunMasks(5, field.shape)
    believed = p[g.idx] + rng.normal(0, 3, (len(g.idx), 2)).clip(-p[g.idx], 29 - p[g.idx])
    got = local_voronoi_cells(field, p, g, masks, 24.0, believed)
    for k in range(5):  # k's cell among itself and the positions it believes
        own = np.vstack([p[k], believed[g.ptr[k] : g.ptr[k + 1]]])
        star = Graph(np.array([0, 4, 4, 4, 4, 4]), np.arange(1, 5))
        alone = local_voronoi_cells(field, own, star, RunMasks(5, field.shape), 24.0)
        np.testing.assert_array_equal(got.mass[k], alone.mass[0])
        np.testing.assert_array_equal(got.centroid_m[k], alone.centroid_m[0])
    same = local_voronoi_cells(field, p, g, masks, 24.0, p[g.idx])
    np.testing.assert_array_equal(same.centroid_m, local_voronoi_cells(field, p, g, masks, 24.0)
                                  .centroid_m)  # fmt: skip


def run(name: str, **changes):
    s = small(**{"sensor.fov_m": 48.0, **changes})  # robots that see enough to move
    field, starts = small_world(s)
    return run_controller(make_controller(name, s, field), s, field, starts, s.run.steps)


def test_a_lossless_channel_changes_nothing_and_counts_d_cvt_messages():
    base = run("decentralized-cvt")
    assert base.comm is not None and base.comm.messages_dropped == 0
    assert base.comm.messages_sent > 0
    assert base.comm.floats_sent % 2 == 0
    assert run("centralized-cvt").comm is None
    tight = run("decentralized-cvt", **{"comm.timeout_steps": 3})  # no effect without losses
    np.testing.assert_array_equal(base.normalized_cost, tight.normalized_cost)


def test_d_cvt_hearing_nothing_is_d_cvt_without_neighbours():
    deaf = run("decentralized-cvt", **{"comm.packet_loss": 1.0})
    alone = run("decentralized-cvt", **{"comm.range_m": 0.0})
    np.testing.assert_array_equal(deaf.normalized_cost, alone.normalized_cost)
    assert deaf.comm is not None
    assert deaf.comm.messages_dropped == deaf.comm.messages_sent > 0


def test_a_lossy_run_is_reproducible_and_differs_from_a_clean_one():
    lossy = {"comm.packet_loss": 0.4, "comm.latency_steps": 1}
    a, b = run("decentralized-cvt", **lossy), run("decentralized-cvt", **lossy)
    np.testing.assert_array_equal(a.normalized_cost, b.normalized_cost)
    assert a.comm == b.comm
    assert not np.array_equal(a.normalized_cost, run("decentralized-cvt").normalized_cost)
    rate = a.comm.messages_dropped / a.comm.messages_sent
    assert 0.25 < rate < 0.55


# ------------------------------------------------------------------ LPAC over the channel
def plain_channel_forward(model, maps, positions, inboxes, sent_by_step):
    """Robot by robot, step by step: each robot keeps a dict of every message it ever sent;
    (y_i)_{l,k+1} = d_i^-1/2 sum over held messages (the one sent at ``sent_step``)."""
    config = model.config
    outputs = []
    sent: dict[tuple[int, int, int], torch.Tensor] = {}  # (robot, step, hop) -> message
    for inbox, m, pos in zip(inboxes, maps, positions, strict=True):
        n = m.shape[0]
        with torch.no_grad():
            x = [model.node_features(m[i : i + 1], pos[i : i + 1])[0] for i in range(n)]
            hop = 0
            for layer in model.gnn:
                shifted = [[x[i]] for i in range(n)]
                for _ in range(config.hops):
                    for i in range(n):
                        d = len(inbox.heard.neighbours(i))
                        sent[i, inbox.step, hop] = max(d, 1) ** -0.5 * shifted[i][-1]
                    for i in range(n):
                        row = range(inbox.heard.ptr[i], inbox.heard.ptr[i + 1])
                        d = len(row)
                        total = torch.zeros_like(shifted[i][-1])
                        for e in row:
                            total = total + sent[int(inbox.heard.idx[e]),
                                                 int(inbox.sent_step[e]), hop]  # fmt: skip
                        shifted[i].append(max(d, 1) ** -0.5 * total)
                    hop += 1
                x = [torch.relu(sum(lin(y) for lin, y in zip(layer.lins, shifted[i], strict=True))
                                + layer.bias) for i in range(n)]  # fmt: skip
            outputs.append(torch.stack([model.mlp(x[i][None])[0] for i in range(n)]))
    return outputs


def test_channel_forward_on_fresh_messages_is_the_centralised_pass():
    model = make_model(SMALL, seed=4)
    network = InferenceModel(model, bf16=False)
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 1, (7, 2))
    graph = disk_graph(p, 0.5)
    maps = torch.rand(7, 4, SMALL.map_size_px, SMALL.map_size_px, generator=torch.Generator()
                      .manual_seed(6))  # fmt: skip
    pos = torch.from_numpy(p.astype(np.float32))
    inbox = Inbox.fresh(0, graph)
    forward = ChannelForward(network, 7, inbox)
    forward.neighbour_positions(inbox, p)
    got = forward(inbox, maps, pos)
    torch.testing.assert_close(got, network(maps, pos, *graph_tensors(graph)), atol=1e-5, rtol=0)


def test_channel_forward_on_stale_and_lost_messages_matches_the_plain_form():
    model = make_model(SMALL, seed=7)
    network = InferenceModel(model, bf16=False)
    n, steps = 6, 8
    ch = channel(n, floats=POSITION_FLOATS, seed=8, packet_loss=0.4, latency_steps=1,
                 timeout_steps=4)  # fmt: skip
    g = torch.Generator().manual_seed(9)
    rng = np.random.default_rng(10)
    inboxes, maps, positions = [], [], []
    for step in range(steps):
        p = rng.uniform(0, 1, (n, 2))
        inbox = ch.exchange(step, disk_graph(p, 0.7))
        assert inbox is not None
        inboxes.append(inbox)
        maps.append(torch.rand(n, 4, SMALL.map_size_px, SMALL.map_size_px, generator=g))
        positions.append(torch.from_numpy(p.astype(np.float32)))
    assert any(np.any(i.age_steps > 1) for i in inboxes)  # some messages are stale
    forward = ChannelForward(network, n, inboxes[0])
    expected = plain_channel_forward(model, maps, positions, inboxes, {})
    for inbox, m, pos, want in zip(inboxes, maps, positions, expected, strict=True):
        forward.neighbour_positions(inbox, pos.double().numpy())
        torch.testing.assert_close(forward(inbox, m, pos), want, atol=2e-5, rtol=0)
    assert message_layout(SMALL)[-1].stop == POSITION_FLOATS + sum(
        SMALL.hops * w for w in [SMALL.gnn_input] + [SMALL.gnn_width] * (SMALL.gnn_layers - 1))


@pytest.fixture(scope="module")
def lpac_runs():
    def go(**changes):
        return run("lpac", **{"run.steps": 12, **changes})
    return go


def test_lpac_over_a_lossless_channel_is_unchanged_and_counts_its_messages(lpac_runs):
    r = lpac_runs()
    assert r.comm is not None and r.comm.messages_sent > 0
    floats = make_controller("lpac", small(), small_world(small())[0]).message_floats
    assert r.comm.floats_sent % floats == 0 and floats == 3176


def test_lpac_hearing_nothing_is_lpac_without_neighbours(lpac_runs):
    deaf = lpac_runs(**{"comm.packet_loss": 1.0})
    alone = lpac_runs(**{"comm.range_m": 1e-3})  # nobody that close
    np.testing.assert_allclose(deaf.normalized_cost, alone.normalized_cost, rtol=0, atol=1e-6)
    delayed = lpac_runs(**{"comm.latency_steps": 2})
    assert delayed.comm is not None and delayed.comm.messages_dropped == 0


def test_lpac_hearing_nothing_centres_its_maps_as_without_a_channel(lpac_runs):
    """With noisy fixes and images mapped at the truth, LPAC over a channel (its robots' own
    maps and messages) centres the maps where the plain form does."""
    noisy = {"run.backend": "kinematic-gps", "physics.gps_noise_sigma_m": 5.0,
             "physics.camera_mapped_at": "true"}  # fmt: skip
    deaf = lpac_runs(**{"comm.packet_loss": 1.0, **noisy})
    alone = lpac_runs(**{"comm.range_m": 1e-3, **noisy})
    np.testing.assert_allclose(deaf.normalized_cost, alone.normalized_cost, rtol=0, atol=1e-6)


def test_summary_json_reports_each_controllers_messages(tmp_path):
    from lpac_physics.cli import main

    toml = tmp_path / "s.toml"
    toml.write_text(
        'name = "lossy"\n[world]\nsize_m = 128.0\nnum_features = 4\nsigma_range_m = [8.0, 12.0]\n'
        '[robots]\ncount = 6\n[sensor]\nfov_m = 16.0\n[comm]\nrange_m = 48.0\npacket_loss = 0.5\n'
        '[control]\nlocal_window_m = 64.0\n[run]\nsteps = 10\n'
        'controllers = ["centralized-cvt", "decentralized-cvt"]\n'
    )
    assert main(["run", str(toml), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["controllers"]["centralized-cvt"]["comm"] is None
    comm = summary["controllers"]["decentralized-cvt"]["comm"]
    assert set(comm) == {"messages_sent", "messages_dropped", "floats_sent"}
    assert 0 < comm["messages_dropped"] < comm["messages_sent"]


def test_a_held_message_that_would_outlive_the_timeout_between_sends_is_refused():
    # 3176 floats at 400 a step: 8 steps a message, held 7 to 14 steps old
    with pytest.raises(ValueError, match=r"up to 14 steps old, past timeout_steps = 10"):
        channel(3, floats=3176, bandwidth_floats=400)
    assert channel(3, floats=3176, bandwidth_floats=400, timeout_steps=14).period == 8
