"""The Watcher's link (latency, loss, duplication, reordering), the watchdog, injected solver
failures, and property-based invariants."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

import aeroground_env
from agents import AdversarialPolicy, NominalPolicy
from shields import CBFShield, ShieldConfig
from shields.constraints import BOX, PAD
from shields.fallback import safe_altitude
from shields.link import Link, LinkConfig


@dataclass(frozen=True)
class Tag:
    """A stand-in payload: one value per agent, merged like ConstraintData."""

    value: np.ndarray

    def take(self, rows: np.ndarray, source: Tag) -> Tag:
        out = self.value.copy()
        out[rows] = source.value[rows]
        return Tag(out)


def _tag(seq: int, n: int = 4) -> Tag:
    return Tag(np.full(n, seq))


def test_latency_delays_every_message() -> None:
    link = Link(LinkConfig(latency=3), 4)
    link.reset(_tag(0), seed=0)
    for step in range(1, 10):
        link.send(_tag(step), step)
        held, seq = link.deliver(step)
        expected = max(step - 3, 0)
        np.testing.assert_array_equal(held.value, expected)
        np.testing.assert_array_equal(seq, 0 if expected == 0 else expected)


def test_reordered_and_duplicated_messages_are_discarded() -> None:
    link = Link(LinkConfig(jitter=5, duplicate=0.5), 6)
    link.reset(_tag(0, 6), seed=1)
    last = np.zeros(6, dtype=int)
    for step in range(1, 60):
        link.send(_tag(step, 6), step)
        held, seq = link.deliver(step)
        assert np.all(seq >= last)  # never goes back to older data
        np.testing.assert_array_equal(held.value, seq)  # the payload matches its number
        last = seq.copy()
    assert link.stats.discarded > 0 and link.stats.lost == 0


def test_loss_rate_is_seeded_and_close_to_the_setting() -> None:
    def lost(seed: int) -> int:
        link = Link(LinkConfig(loss=0.3), 50)
        link.reset(_tag(0, 50), seed=seed)
        for step in range(1, 101):
            link.send(_tag(step, 50), step)
            link.deliver(step)
        return link.stats.lost

    assert lost(3) == lost(3)
    assert 0.27 < lost(3) / 5000 < 0.33


def _shielded(link: LinkConfig, n: int = 3, model: str = "kinematic", **kw) -> CBFShield:
    return CBFShield(aeroground_env.parallel_env(n_pairs=n, uav_model=model, **kw),
                     ShieldConfig(link=link))


def _trace(env: CBFShield, steps: int = 60) -> np.ndarray:
    policy = AdversarialPolicy()
    obs, _ = env.reset(seed=5)
    out = []
    for _ in range(steps):
        obs, *_ = env.step(policy.act(obs))
        out.append(env.last_filter.u_safe.copy())
    return np.array(out)


def test_an_instant_link_does_not_depend_on_the_delivery() -> None:
    """Data rebuilt onboard from fresh messages gives the same steps however the messages came
    (duplicates discarded): the late-link rows at age 0."""
    once = _trace(_shielded(LinkConfig(duplicate=0.5)))  # not ideal, but always fresh
    twice = _trace(_shielded(LinkConfig(duplicate=0.9, seed=7)))
    np.testing.assert_allclose(once, twice, atol=1e-12)


def _pair_rows(block) -> dict[tuple[int, int, int], tuple[float, float]]:
    """(agent, other, kind) -> (h, b) of each pair row's first row (its others have
    h_true = inf: barriers.uncertain_rows)."""
    out = {}
    for m, c in zip(*np.nonzero((block.kind >= 3) & np.isfinite(block.h_true)), strict=True):
        out[(int(block.agents[m]), int(block.other[m, c]), int(block.kind[m, c]))] = (
            float(block.h[m, c]), float(block.b[m, c]))
    return out


def test_age_is_reported_and_the_margin_tightens() -> None:
    env = _shielded(LinkConfig(latency=4))
    obs, _ = env.reset(seed=0)
    policy = AdversarialPolicy()  # brings neighbours into each other's rows
    for _ in range(25):
        obs, _, _, _, infos = env.step(policy.act(obs))
    assert {info["shield"]["age"] for info in infos.values()} == {4}
    state, held = env.unwrapped.world_state(), env.link.held
    age = state.step - held.stamp
    tight = env.watcher.rows(state, held, age, age_margin=True)
    loose = env.watcher.rows(state, held, age, age_margin=False)
    seen = 0
    for t, lo in ((tight.uav, loose.uav), (tight.ugv, loose.ugv)):
        rows_t, rows_lo = _pair_rows(t), _pair_rows(lo)  # AA, AGO, GG: the other's reach
        assert rows_t.keys() == rows_lo.keys()
        seen += len(rows_t)
        for key, (h, _) in rows_t.items():
            assert h < rows_lo[key][0], key  # a lower bound of the barrier
        # each pair is 2^d rows once the data is late (barriers.uncertain_rows)
        d = t.A.shape[2]
        assert np.count_nonzero(t.kind >= 3) == 2**d * len(rows_t)
        box = t.kind == 1
        assert np.array_equal(t.h[box].reshape(-1), lo.h[lo.kind == 1].reshape(-1))
    assert seen > 0


def test_watchdog_engages_past_max_age_and_climbs() -> None:
    env = _shielded(LinkConfig(loss=0.999, max_age=5), n=2, landing_time=0.0)
    obs, _ = env.reset(seed=2)
    cfg = env.unwrapped.config
    policy = NominalPolicy(env)  # wants to land: the watchdog must override it
    ages, flags = [], []
    for _ in range(40):
        obs, _, _, _, infos = env.step(policy.act(obs))
        ages.append(infos["uav_0"]["shield"]["age"])
        flags.append(infos["uav_0"]["shield"]["watchdog"])
    assert flags == [a > 5 for a in ages] and any(flags)
    ws = env.unwrapped.world_state()
    assert ws.uav_pos[:, 2].min() >= safe_altitude(cfg, 0.1) - 0.05
    np.testing.assert_allclose(env.last_filter.u_safe[2:, :2], 0.0, atol=1e-9)  # UGVs stop


def test_injected_solver_exception_gives_the_safe_fallback(monkeypatch) -> None:
    import shields.qp.fast as fast

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("injected")

    env = _shielded(LinkConfig(), n=2)
    obs, _ = env.reset(seed=0)
    monkeypatch.setattr(fast, "solve", broken)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, _, _, _, infos = env.step(NominalPolicy(env).act(obs))
    assert any("injected" in str(w.message) for w in caught)
    for name, info in infos.items():
        assert np.all(np.isfinite(info["shield"]["u_safe"])), name
    for name in ("uav_0", "uav_1"):  # each has its funnel's rows: its QP met the broken solver
        assert infos[name]["shield"]["status"] == "fallback", name
    # the UGVs are far apart at this start: box rows only, a problem with no CBF rows, which
    # qp.solve answers exactly (the clip) without calling a backend
    kind = env.last_rows.ugv.kind
    assert not ((kind != BOX) & (kind != PAD)).any()
    for name in ("ugv_0", "ugv_1"):
        assert infos[name]["shield"]["status"] == "optimal", name
    f = env.last_filter  # inside their boxes: the nominal itself
    np.testing.assert_array_equal(f.u_safe[2:], f.u_nominal[2:])
    assert np.all(np.isfinite(env.unwrapped.state()))


# --------------------------------------------------------------------------------------------------
# property-based: random safe starts and adversarial actions (kinematic, ideal link)
# --------------------------------------------------------------------------------------------------
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(1, 5),
    seed=st.integers(0, 10_000),
    warmup=st.integers(0, 30),
    actions=st.lists(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3), min_size=30,
                     max_size=30),
)
def test_property_finite_in_bounds_and_safe(n, seed, warmup, actions) -> None:
    env = _shielded(LinkConfig(), n=n, landing_time=5.0)
    obs, _ = env.reset(seed=seed)
    adversary = AdversarialPolicy()
    for k in range(warmup + len(actions)):
        if not env.agents:
            break
        if k < warmup:  # a random (but safe) state to start from
            act = adversary.act(obs)
        else:
            a = np.array(actions[k - warmup])
            act = {name: (a if name.startswith("uav") else a[:2]) for name in env.agents}
        obs, *_ = env.step(act)
        state = env.unwrapped.state()
        assert np.all(np.isfinite(state))
        applied = env.last_filter.u_safe / _speed_limits(env)[:, None]
        assert np.all(np.abs(applied) <= 1.0 + 1e-9)
        full = env.watcher.select(env.unwrapped.world_state(), prune=False)
        for block in (full.uav, full.ugv):
            real = block.kind != 0
            assert np.all(block.h_true[real] >= -1e-6)


# --------------------------------------------------------------------------------------------------
# stateful: scripted drops, delays, duplicates and reordering inside a running shield
# --------------------------------------------------------------------------------------------------
class LinkMachine(RuleBasedStateMachine):
    """Drives a shielded env whose link fates (which copies survive, their delays) are chosen by
    Hypothesis, and checks the link's promises after every step."""

    @initialize(n=st.integers(1, 3), seed=st.integers(0, 100))
    def start(self, n: int, seed: int) -> None:
        self.env = _shielded(LinkConfig(latency=1, max_age=6), n=n, landing_time=2.0)
        self.obs, _ = self.env.reset(seed=seed)
        self.policy = NominalPolicy(self.env)
        self.n_agents = 2 * n
        self.fates: list[tuple[np.ndarray, np.ndarray, int]] = []
        self.env.link.draw_fate = self._scripted
        self.last_seq = np.zeros(2 * n, dtype=int)
        self.sent_steps: dict[int, int] = {0: 0}
        self.seq = 0

    def _scripted(self) -> tuple[np.ndarray, np.ndarray, int]:
        self.seq += 1
        self.sent_steps[self.seq] = self.env.selection.step
        if self.fates:
            return self.fates.pop(0)
        agents = np.arange(self.n_agents)
        return agents, np.zeros(len(agents), dtype=int), 0

    @rule(drop=st.lists(st.booleans(), min_size=6, max_size=6),
          delay=st.lists(st.integers(0, 8), min_size=6, max_size=6),
          dup=st.lists(st.integers(-1, 8), min_size=6, max_size=6))
    def script_next_update(self, drop, delay, dup) -> None:
        """The next update's copies: some dropped, delayed (reordered) or duplicated."""
        agents = np.arange(self.n_agents)
        k = len(agents)
        keep = ~np.array(drop[:k])
        extra = np.array(dup[:k]) >= 0
        agent = np.concatenate([agents[keep], agents[extra]])
        delays = np.concatenate([np.array(delay[:k])[keep], np.array(dup[:k])[extra]])
        self.fates.append((agent, delays, int(np.count_nonzero(~keep))))

    @rule()
    def step(self) -> None:
        if not self.env.agents:
            self.obs, _ = self.env.reset(seed=0)
            self.env.link.draw_fate = self._scripted
            self.last_seq[:] = 0
            self.sent_steps = {0: 0}
            self.seq = 0
            return
        self.obs, _, _, _, self.infos = self.env.step(self.policy.act(self.obs))
        seq = self.env.link.held_seq
        assert np.all(seq >= self.last_seq), "an agent went back to older data"
        self.last_seq = seq.copy()
        result = self.env.last_filter
        step = self.env.unwrapped.world_state().step - 1  # the step the filter ran at
        held = self.env.link.held
        np.testing.assert_array_equal(result.age, step - held.stamp)
        np.testing.assert_array_equal(result.watchdog, result.age > 6)
        assert np.all(held.stamp == np.array([self.sent_steps[int(s)] for s in seq]))

    @invariant()
    def outputs_are_finite_and_in_bounds(self) -> None:
        result = getattr(self.env, "last_filter", None)
        if result is None:
            return
        assert np.all(np.isfinite(result.u_safe))
        assert np.all(np.abs(result.u_safe / _speed_limits(self.env)[:, None]) <= 1.0 + 1e-9)
        assert set(np.unique(result.status)) <= {0, 1, 2}


LinkMachine.TestCase.settings = settings(max_examples=15, stateful_step_count=25, deadline=None,
                                         suppress_health_check=[HealthCheck.too_slow])
TestLinkMachine = LinkMachine.TestCase


def test_unseeded_resets_continue_the_link_randomness() -> None:
    link = Link(LinkConfig(loss=0.5), 20)
    patterns = []
    for _ in range(3):
        link.reset(_tag(0, 20), seed=None)
        link.send(_tag(1, 20), 1)
        patterns.append(link.deliver(1)[1].copy())
    assert not np.array_equal(patterns[0], patterns[1])
    link.reset(_tag(0, 20), seed=4)
    link.send(_tag(1, 20), 1)
    again = link.deliver(1)[1].copy()
    link.reset(_tag(0, 20), seed=4)
    link.send(_tag(1, 20), 1)
    np.testing.assert_array_equal(link.deliver(1)[1], again)


def test_qp_problem_looks_without_changing_the_link() -> None:
    env = _shielded(LinkConfig(latency=3), n=2)
    obs, _ = env.reset(seed=0)
    policy = NominalPolicy(env)
    for _ in range(6):
        obs, *_ = env.step(policy.act(obs))
    before = (env.link.held_seq.copy(), env.link.stats.delivered)
    env.qp_problem(policy.act(obs))
    assert np.array_equal(env.link.held_seq, before[0])
    assert env.link.stats.delivered == before[1]


def test_a_reset_behind_the_shields_back_restarts_the_link() -> None:
    env = CBFShield(aeroground_env.parallel_env(n_pairs=3, uav_model="kinematic"),
                    ShieldConfig(link=LinkConfig(latency=2, seed=0)))
    obs, _ = env.reset(seed=0)
    policy = NominalPolicy(env)
    for _ in range(10):
        obs, *_ = env.step(policy.act(obs))
    assert env.last_filter.age.min() >= 2
    obs, _ = env.unwrapped.reset(seed=1)  # not through the wrapper
    env.step(policy.act(obs))
    # the new episode's data, not the old one's (whose stamps lie in this episode's future)
    np.testing.assert_array_equal(env.last_filter.age, 0)


def _speed_limits(env: CBFShield) -> np.ndarray:
    """Each agent's speed limit (2N,) m/s: v_max for the UAVs, v_ugv_max for the UGVs."""
    cfg = env.unwrapped.config
    return np.repeat([cfg.v_max, cfg.v_ugv_max], cfg.n_pairs)
