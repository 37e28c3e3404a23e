"""DQN agent: decisions, masks, epsilon, the executed-pixel loss, checkpoints and exact resume."""

import dataclasses
import math
import pickle

import numpy as np
import pytest
import torch

from policy_node.agent import (
    CHECKPOINT_FILE, AgentConfig, CheckpointError, DQNAgent, EpsilonSchedule, Transition, executed_pixel_loss,
    valid_masks,
)
from policy_node.actions import GRASP, PUSH
from policy_node.state import Observation

torch.set_num_threads(2)
SIZE = 64


def scene(seed: int) -> Observation:
    rng = np.random.default_rng(seed)
    color = np.full((SIZE, SIZE, 3), (120, 110, 100), np.uint8)
    depth = np.zeros((SIZE, SIZE), np.float32)
    for _ in range(3):
        r, c = rng.integers(8, SIZE - 8, 2)
        color[r - 4:r + 4, c - 4:c + 4] = rng.integers(0, 255, 3)
        depth[r - 4:r + 4, c - 4:c + 4] = rng.uniform(0.02, 0.05)
    depth[rng.random(depth.shape) < 0.01] = np.nan
    return Observation(color, depth, stamp_ns=seed)


def small_config(**overrides) -> AgentConfig:
    base = dict(lr=1e-3, batch_size=2, replay="tail_prioritized", tail_length=4, seed=3, epsilon_decay_steps=5)
    base.update(overrides)
    return AgentConfig(**base)


def run_steps(agent: DQNAgent, seeds) -> list[tuple]:
    """Drive the online loop over the scenes `seeds`; returns the decisions taken."""
    taken = []
    state = scene(seeds[0])
    decision = agent.decide(state)
    for seed in seeds[1:]:
        nxt = scene(seed)
        next_decision = agent.decide(nxt)
        reward = 1.0 if decision.primitive == "grasp" and seed % 3 == 0 else 0.0
        agent.learn(Transition(state, decision, reward, future=reward > 0, next_state=nxt,
                               next_value=next_decision.max_q))
        taken.append((decision.primitive, decision.rotation, decision.row, decision.col, decision.explored))
        state, decision = nxt, next_decision
    return taken


def test_config_validation():
    with pytest.raises(ValueError, match="replay"):
        AgentConfig(replay="tails")
    with pytest.raises(ValueError, match="optimizer"):
        AgentConfig(optimizer="rmsprop")
    with pytest.raises(ValueError, match="epsilon_start"):
        AgentConfig(epsilon_start=1.5)
    with pytest.raises(ValueError, match="unknown agent config keys"):
        AgentConfig.from_dict({"learning_rate": 0.1})
    assert AgentConfig.from_dict(AgentConfig(lr=0.5).to_dict()).lr == 0.5


def test_epsilon_schedule_decays_from_start_to_end():
    eps = EpsilonSchedule(0.5, 0.05, 100)
    assert eps(0) == 0.5
    assert eps(100) == pytest.approx(0.05 + 0.45 / math.e)
    assert eps(10_000) == pytest.approx(0.05)
    assert all(eps(t) >= eps(t + 1) for t in range(0, 500, 7))
    assert EpsilonSchedule(0.5, 0.1, 0)(0) == 0.1


def test_valid_masks():
    obs = scene(1)
    cfg = AgentConfig(push_reach_cells=3)
    masks = valid_masks(obs.depth, cfg)
    objects = np.nan_to_num(obs.depth) > cfg.min_object_height
    np.testing.assert_array_equal(masks[GRASP], objects)
    assert masks[PUSH][objects].all() and masks[PUSH].sum() > objects.sum()
    assert not valid_masks(obs.depth, AgentConfig(grasp_only=True))[PUSH].any()
    assert valid_masks(np.zeros((8, 8)), cfg).all()  # no object seen: anything goes
    assert valid_masks(obs.depth, AgentConfig(mask_empty_cells=False)).all()


def test_decisions_are_valid_and_carry_q_maps():
    agent = DQNAgent(small_config())
    obs = scene(2)
    masks = valid_masks(obs.depth, agent.config)
    for explore in (False, True, True, True):
        d = agent.decide(obs, explore=explore)
        assert d.explored == explore
        assert masks[d.primitive_index, d.row, d.col]
        assert 0 <= d.rotation < 16
        assert d.q_maps.shape == (2, 16, SIZE, SIZE) and d.q_map().shape == (SIZE, SIZE)
        assert d.q_value == pytest.approx(float(d.q_maps[d.primitive_index, d.rotation, d.row, d.col]))
        assert d.decision_ms > 0
    greedy = agent.decide(obs, explore=False)
    masked = torch.where(torch.from_numpy(masks)[:, None], greedy.q_maps, -torch.inf)
    assert greedy.q_value == pytest.approx(float(masked.max())) == pytest.approx(greedy.max_q)
    assert agent.steps == 5


def test_executed_pixel_loss_only_touches_the_executed_primitives():
    q = torch.zeros(2, 2, requires_grad=True)  # Q of both primitives at each sample's executed cell
    loss, predicted = executed_pixel_loss(q, torch.tensor([0, 1]), torch.tensor([1.0, -0.5]))
    loss.backward()
    nonzero = torch.nonzero(q.grad).tolist()
    assert nonzero == [[0, 0], [1, 1]]
    assert predicted.tolist() == [0.0, 0.0]
    assert float(loss.detach()) == pytest.approx((0.5 * 1.0 ** 2 + 0.5 * 0.5 ** 2) / 2)  # Huber, quadratic zone
    big, _ = executed_pixel_loss(torch.zeros(1, 2), torch.tensor([0]), torch.tensor([3.0]))
    assert float(big) == pytest.approx(3.0 - 0.5)  # linear beyond delta = 1


@pytest.mark.parametrize("network", ["narrow", "small"])
def test_learning_moves_the_executed_q_towards_the_label(network):
    agent = DQNAgent(small_config(replay="none", lr=1e-3, network=network))
    obs = scene(4)
    d = agent.decide(obs, explore=False)
    before = d.q_value
    for _ in range(8):
        stats = agent.learn(Transition(obs, d, 1.0, future=False))
    after = float(agent.q_maps(obs)[d.primitive_index, d.rotation, d.row, d.col])
    assert stats.label == 1.0 and stats.replayed == 0 and math.isnan(stats.replay_loss)
    assert after > before + 0.2
    assert agent.updates == 8 and agent.replay_updates == 0 and len(agent.memory) == 8


def test_label_uses_the_future_term_and_memory_records_it():
    agent = DQNAgent(small_config(gamma=0.5))
    s, s2 = scene(5), scene(6)
    d = agent.decide(s)
    stats = agent.learn(Transition(s, d, 0.5, future=True, next_state=s2, next_value=0.8))
    assert stats.label == pytest.approx(0.9)
    (sample,) = agent.memory.get([0])
    assert sample.label == pytest.approx(0.9) and sample.next_value == pytest.approx(0.8)
    assert sample.predicted == pytest.approx(d.q_value)


def test_relabelling_recomputes_the_future_term():
    agent = DQNAgent(small_config(replay="uniform", replay_relabel=True, batch_size=1))
    s, s2 = scene(1), scene(2)
    agent.learn(Transition(s, agent.decide(s), 0.5, future=True, next_state=s2, next_value=123.0))
    assert agent.memory.column("label")[0] == pytest.approx(0.5 + 0.5 * 123.0)  # stale on purpose
    agent.learn(Transition(s2, agent.decide(s2), 0.0, future=False))  # replays experience 0
    (sample,) = agent.memory.get([0])
    assert agent.memory.column("replays")[0] == 1
    assert abs(sample.next_value) < 10.0, "max Q(s') recomputed by the current network"
    assert sample.label == pytest.approx(0.5 + 0.5 * sample.next_value)


def test_eval_mode_is_greedy_and_never_learns():
    agent = DQNAgent(small_config(epsilon_end=1.0, epsilon_start=1.0), eval_mode=True)
    obs = scene(7)
    d1, d2 = agent.decide(obs), agent.decide(obs)
    assert not d1.explored and d1.epsilon == 0.0
    assert (d1.rotation, d1.row, d1.col) == (d2.rotation, d2.row, d2.col)
    assert agent.learn(Transition(obs, d1, 1.0, future=False)) is None
    assert len(agent.memory) == 0 and agent.steps == 0 and agent.updates == 0


def parameters(agent):
    return [p.detach().clone() for p in agent.net.parameters()]


def test_checkpoint_round_trip(tmp_path):
    agent = DQNAgent(small_config())
    run_steps(agent, [1, 2, 3, 4, 5])
    path = agent.save(tmp_path, extra={"attempts": 4, "successes": 1})
    assert path == tmp_path / CHECKPOINT_FILE
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files[0] == CHECKPOINT_FILE and files[1].startswith("replay-") and len(files) == 2
    back, extra = DQNAgent.load(tmp_path)
    assert extra == {"attempts": 4, "successes": 1}
    assert back.config == agent.config and back.counters() == agent.counters()
    for a, b in zip(parameters(agent), parameters(back)):
        assert torch.equal(a, b)
    assert len(back.memory) == len(agent.memory) == 4
    np.testing.assert_array_equal(back.memory.column("label"), agent.memory.column("label"))
    assert back.rng.bit_generator.state == agent.rng.bit_generator.state
    # saving again replaces the replay file rather than piling up copies
    run_steps(agent, [6, 7])
    agent.save(tmp_path)
    assert len(list(tmp_path.glob("replay-*.npz"))) == 1


@pytest.mark.slow  # trains two agents side by side
def test_resume_continues_exactly(tmp_path):
    seeds = list(range(10, 22))
    straight = DQNAgent(small_config())
    first = run_steps(straight, seeds[:6])
    straight.save(tmp_path)
    rest_straight = run_steps(straight, seeds[5:])

    resumed, _ = DQNAgent.load(tmp_path)
    rest_resumed = run_steps(resumed, seeds[5:])
    assert rest_resumed == rest_straight and len(first) == 5
    assert resumed.counters() == straight.counters()
    for a, b in zip(parameters(straight), parameters(resumed)):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(resumed.memory.column("predicted"), straight.memory.column("predicted"))


def test_config_overrides_on_load(tmp_path):
    agent = DQNAgent(small_config())
    run_steps(agent, [1, 2, 3])
    agent.save(tmp_path)
    other, _ = DQNAgent.load(tmp_path, small_config(replay="uniform", lr=5e-4))
    assert other.config.replay == "uniform" and other.optimizer.param_groups[0]["lr"] == 5e-4
    assert other.steps == agent.steps
    with pytest.raises(CheckpointError, match="use_target_mask"):
        DQNAgent.load(tmp_path, small_config(use_target_mask=True))
    evaluator, _ = DQNAgent.load(tmp_path, eval_mode=True)
    assert evaluator.eval_mode and evaluator.current_epsilon() == 0.0


class Exploit:
    """Unpickling this would create a file: the safe loader must refuse it."""

    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        return (open, (self.target, "w"))


def test_bad_checkpoints_give_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        DQNAgent.load(tmp_path / "nowhere")

    agent = DQNAgent(small_config())
    run_steps(agent, [1, 2, 3])
    good = tmp_path / "good"
    agent.save(good)
    data = (good / CHECKPOINT_FILE).read_bytes()

    truncated = tmp_path / "truncated"
    truncated.mkdir()
    (truncated / CHECKPOINT_FILE).write_bytes(data[: len(data) // 3])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        DQNAgent.load(truncated)

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a checkpoint at all" * 10)
    with pytest.raises(CheckpointError):
        DQNAgent.load(garbage)

    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(2)}}, foreign)
    with pytest.raises(CheckpointError, match="foreign"):
        DQNAgent.load(foreign)

    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "grasp_cell.policy/1", "payload": Exploit(str(marker))}, evil)
    with pytest.raises(CheckpointError, match="weights_only"):
        DQNAgent.load(evil)
    assert not marker.exists(), "loading must never execute code"

    for replay in good.glob("replay-*.npz"):
        replay.unlink()
    with pytest.raises(CheckpointError, match="replay"):
        DQNAgent.load(good)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_plain_pickle_is_not_a_checkpoint(tmp_path):
    path = tmp_path / "plain.pt"
    path.write_bytes(pickle.dumps({"format": "grasp_cell.policy/1"}))
    with pytest.raises(CheckpointError):
        DQNAgent.load(path)


def test_thread_counts():
    from policy_node.agent import available_cores, resolve_threads
    cores = available_cores()
    assert resolve_threads(0, 0) == (cores, max(1, cores - 1))
    assert resolve_threads(3, 2) == (3, 2)
    with pytest.raises(ValueError):
        AgentConfig(learn_threads=-1)
    agent = DQNAgent(small_config(threads=2, learn_threads=1))
    agent.decide(scene(1))
    assert torch.get_num_threads() == 2
    run_steps(agent, [1, 2])
    assert torch.get_num_threads() == 1
    torch.set_num_threads(2)


def test_avoid_skips_actions_that_already_failed_here():
    agent = DQNAgent(small_config(), eval_mode=True)
    obs = scene(8)
    first = agent.decide(obs)
    avoid = [(first.primitive_index, first.rotation, first.row, first.col)]
    second = agent.decide(obs, avoid=avoid)
    same_place = abs(second.row - first.row) <= 4 and abs(second.col - first.col) <= 4
    same_rotation = second.rotation in (first.rotation, (first.rotation + 8) % 16) if first.primitive == "grasp" \
        else second.rotation == first.rotation
    assert not (second.primitive == first.primitive and same_place and same_rotation)
    assert second.max_q == pytest.approx(first.max_q)  # the state's value is unchanged
    assert second.q_value <= first.q_value


@pytest.mark.slow  # trains two agents side by side
@pytest.mark.parametrize("network", ["shared", "small"])
def test_updates_on_executed_windows_match_updates_on_full_q_maps(network):
    """The windowed trunk (the network's executed_q) trains exactly as picking the pixel from full Q maps."""
    from policy_node.policy_bench import synthetic_tabletop

    config = AgentConfig(network=network, seed=4, precision="fp32", batch_size=4, threads=1, learn_threads=1)
    windowed, full_maps = DQNAgent(config), DQNAgent(dataclasses.replace(config, windowed_update=False))
    trunk_inputs = []  # what the full-map agent's trunk sees: whole (rotated) squares, never a window
    trunk = full_maps.net.trunk if network == "small" else full_maps.net.encoder
    trunk.register_forward_hook(lambda module, args, out: trunk_inputs.append(args[0].shape[-1]))
    scenes = [synthetic_tabletop(seed) for seed in range(4)]
    for k in range(6):
        s, s_next = scenes[k % 4], scenes[(k + 1) % 4]
        a, b = windowed.decide(s), full_maps.decide(s)
        assert (a.primitive, a.rotation, a.row, a.col) == (b.primitive, b.rotation, b.row, b.col)
        stats_a = windowed.learn(Transition(s, a, float(k % 2), True, s_next, a.max_q))
        stats_b = full_maps.learn(Transition(s, b, float(k % 2), True, s_next, b.max_q))
        assert stats_a.loss == pytest.approx(stats_b.loss, rel=1e-4, abs=1e-7)
    assert trunk_inputs and set(trunk_inputs) == {full_maps.net.prepare(full_maps._input([scenes[0]]))[0].shape[-1]}
    for p_a, p_b in zip(windowed.net.parameters(), full_maps.net.parameters()):
        assert torch.allclose(p_a, p_b, rtol=1e-4, atol=1e-6)


def test_one_slow_decision_does_not_move_the_automatic_threads_but_lasting_load_does():
    from policy_node.agent import ThreadChooser

    def run(times_on_two, chooser):
        picks = []
        for ms_on_two in times_on_two:
            threads = chooser.choose()
            picks.append(threads)
            chooser.record(threads, ms_on_two if threads == 2 else 30.0)
        return picks

    chooser = ThreadChooser(2, probe_every=25)
    # the first decision on either count builds its threads and kernels (60 ms on 2): not counted
    assert run([60.0, 20.0], chooser) == [2, 2]
    # 2 threads take 20 ms, one decision among them 200 ms (another process's work on its cores)
    picks = run([20.0, 20.0] + [20.0] * 8 + [200.0] + [20.0] * 11, chooser)
    assert picks[:2] == [1, 1] and set(picks[2:]) == {2}  # a running mean went to 1 thread here
    # 2 threads now take 120 ms for good: within a window the median turns
    picks = run([120.0] * 8, chooser)
    assert picks[-4:] == [1, 1, 1, 1]
    # the load ends: the next probe of 2 threads (every 25th decision) is faster than 1 thread, and wins at once
    picks = run([20.0] * 30, chooser)
    probe = picks.index(2)
    assert chooser.decisions - len(picks) + probe + 1 == 50 and set(picks[probe:]) == {2}


def test_automatic_decision_threads_pick_the_faster_count_and_change_no_q_value():
    from policy_node.agent import ThreadChooser
    from policy_node.policy_bench import synthetic_tabletop

    chooser = ThreadChooser(2, probe_every=5)
    picks = []
    for _ in range(20):
        threads = chooser.choose()
        picks.append(threads)
        chooser.record(threads, 10.0 if threads == 1 else 30.0)  # one thread is the faster here
    assert picks[:4] == [2, 2, 1, 1] and picks[-2] == 1  # each count's first decision is its warm-up
    assert [k + 1 for k, t in enumerate(picks) if t == 2][2:] == [5, 10, 15, 20]  # the slower re-timed every fifth
    assert ThreadChooser(1).options == (1,)

    agent = DQNAgent(AgentConfig(seed=0), eval_mode=True)
    obs = synthetic_tabletop(1)
    torch.set_num_threads(1)
    one = agent.q_maps(obs)
    torch.set_num_threads(2)
    two = agent.q_maps(obs)
    assert torch.equal(one, two)  # bit for bit: the thread count is a matter of time only


def test_kept_inputs_of_replayed_states_leave_the_same_weights_bit_for_bit():
    """Replayed states' prepared inputs are kept (PreparedInputs); training with them kept and without gives
    the same weights exactly, and an entry serves only the very object it was made for."""
    from policy_node.agent import PreparedInputs
    from policy_node.policy_bench import synthetic_tabletop

    config = AgentConfig(seed=5, precision="fp32", batch_size=4, threads=1, learn_threads=1)
    kept, fresh = DQNAgent(config), DQNAgent(config)
    fresh.prepared.capacity = 0  # every input prepared afresh
    scenes = [synthetic_tabletop(seed) for seed in range(3)]
    for k in range(6):
        s, s_next = scenes[k % 3], scenes[(k + 1) % 3]
        a, b = kept.decide(s), fresh.decide(s)
        assert (a.primitive, a.rotation, a.row, a.col) == (b.primitive, b.rotation, b.row, b.col)
        kept.learn(Transition(s, a, float(k % 2), True, s_next, a.max_q))
        fresh.learn(Transition(s, b, float(k % 2), True, s_next, b.max_q))
    assert len(kept.prepared) > 0 and len(fresh.prepared) == 0
    for p_a, p_b in zip(kept.net.parameters(), fresh.net.parameters()):
        assert torch.equal(p_a, p_b)

    made = []
    inputs = PreparedInputs(capacity=2)
    first, second, third = (synthetic_tabletop(seed) for seed in range(3))
    make = lambda obs: made.append(obs) or len(made)  # noqa: E731
    assert inputs.get(first, make) == 1 and inputs.get(first, make) == 1
    twin = Observation(first.color, first.depth)  # equal content, another object: its own entry
    assert inputs.get(twin, make) == 2
    inputs.get(second, make), inputs.get(third, make)  # capacity 2: first is dropped
    assert inputs.get(first, make) == 5 and len(inputs) == 2
    made.clear()
    del first, twin, second  # freed observations take their inputs with them
    assert len(inputs) == 1 and inputs.get(third, make) == 4


def test_a_grasp_only_agent_skips_the_push_head_and_decides_the_same():
    """grasp_only decisions compute no push maps (-inf there) and choose exactly what the full maps give."""
    from policy_node.policy_bench import synthetic_tabletop
    from policy_node.network import PixelQNetwork

    config = AgentConfig(seed=6, precision="fp32", batch_size=2, threads=1, learn_threads=1, grasp_only=True)
    skipping, both = DQNAgent(config), DQNAgent(config)
    both.net.q_maps = lambda x, heads=None: PixelQNetwork.q_maps(both.net, x)  # every head, as before
    scenes = [synthetic_tabletop(seed) for seed in range(3)]
    for k in range(5):
        s, s_next = scenes[k % 3], scenes[(k + 1) % 3]
        a, b = skipping.decide(s), both.decide(s)
        assert (a.primitive, a.rotation, a.row, a.col, a.explored) == (b.primitive, b.rotation, b.row, b.col, b.explored)
        assert a.primitive == "grasp" and a.max_q == b.max_q and a.q_value == b.q_value
        assert torch.equal(a.q_maps[GRASP], b.q_maps[GRASP])
        assert torch.isneginf(a.q_maps[PUSH]).all() and torch.isfinite(b.q_maps[PUSH]).all()
        skipping.learn(Transition(s, a, float(k % 2), True, s_next, a.max_q))
        both.learn(Transition(s, b, float(k % 2), True, s_next, b.max_q))


def test_an_update_trains_a_grasp_at_its_rotation_and_the_half_turn_a_push_at_its_own_alone():
    """Known answer for the grasp symmetry: the rotations the executed-pixel loss reads, sample by sample."""
    from policy_node.policy_bench import synthetic_tabletop

    agent = DQNAgent(AgentConfig(seed=2, precision="fp32", batch_size=0, threads=1, learn_threads=1))
    trained = []
    executed_q = agent.net.executed_q

    def spy(x, rotations, rows, cols, **kwargs):
        trained.append((rotations.tolist(), rows.tolist(), cols.tolist()))
        return executed_q(x, rotations, rows, cols, **kwargs)

    agent.net.executed_q = spy
    s = synthetic_tabletop(0)
    for primitive, rotation in (("grasp", 3), ("grasp", 13), ("push", 5)):
        decision = agent.decide(s)
        decision.primitive, decision.rotation, decision.row, decision.col = primitive, rotation, 100, 120
        agent.learn(Transition(s, decision, 1.0, False))
    assert trained == [([3, 11], [100, 100], [120, 120]), ([13, 5], [100, 100], [120, 120]), ([5], [100], [120])]


def test_first_argmax_is_torch_argmax_ties_and_infinities_included():
    from policy_node.acting import first_argmax

    rng = torch.Generator().manual_seed(0)
    cases = [torch.randn(2, 16, 224, 224, generator=rng), torch.zeros(2, 3, 5, 7), torch.full((4, 6), -math.inf),
             torch.randint(0, 3, (2, 4, 9, 11), generator=rng).float(), torch.randn(13, generator=rng)]
    tied = torch.randn(2, 4, 8, 8, generator=rng)
    tied[1, 2, 3, 4] = tied[0, 3, 7, 1] = tied[0, 3, 0, 5] = tied.max() + 1  # three maxima, several rows apart
    with_nan = torch.randn(2, 4, 8, 8, generator=rng)
    with_nan[1, 0, 2, 2] = math.nan
    masked = torch.randn(2, 16, 20, 20, generator=rng).masked_fill(torch.rand(2, 1, 20, 20, generator=rng) > 0.3,
                                                                   -math.inf)
    for values in cases + [tied, with_nan, masked]:
        assert first_argmax(values) == int(torch.argmax(values))


def test_every_rotation_in_order_reads_the_cached_grids_and_any_other_order_a_gathered_copy():
    from policy_node.network import NetworkConfig, PixelQNetwork

    net = PixelQNetwork(NetworkConfig.preset("narrow"))
    grids = net.rotation_grids(40)
    assert net.grids_at(40, torch.arange(16)) is grids
    shuffled = torch.tensor([3, 1, 2, 0, *range(4, 16)])
    assert torch.equal(net.grids_at(40, shuffled), grids[shuffled])
    assert torch.equal(net.grids_at(40, torch.tensor([5, 5])), grids[[5, 5]])
    assert net.grids_at(40, torch.arange(16), back=True) is net.rotation_grids(40, back=True)
