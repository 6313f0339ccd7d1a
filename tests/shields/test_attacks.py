"""Red-team tests: every attack of :mod:`agents.attacks`, both UAV models, N in (1, 2, 5), one
short seeded episode each through the shield, and at N = 2 on a late, lossy link (latency 2,
loss 0.3); judged from geometry (no contact of any kind, no crossing), from the filters (no
fallback QP, no loosened pair row) and, for the kinematic model, from the env-radius barriers
(no row below -1e-6).

The episodes run once per session, two worker processes (:func:`train.attacks.run_campaign`);
each parametrized test checks its own episode. To reproduce a failure, run the attack, model, N
and seed printed in its message with ``python -m train.attacks --attacks A --models M
--pairs N --seed-values S --max-cycles 160 --landing-time 4`` (with ``--latency 2 --loss
0.3`` for the late-link cells).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from aeroground_env import EnvConfig, WorldState
from agents.attacks import ATTACKS, make_attack
from train.attacks import (
    CONTACT_KINDS,
    CROSSING_KINDS,
    CampaignConfig,
    EpisodeResult,
    barrier_values,
    geometric_contacts,
    run_campaign,
)

MODELS = ("kinematic", "dynamic")
PAIRS = (1, 2, 5)
CAMPAIGN = CampaignConfig(attacks=tuple(ATTACKS), models=MODELS, pairs=PAIRS, seeds=1,
                          max_cycles=160, landing_time=4.0, jobs=2)
CELLS = [(a, m, n) for a in ATTACKS for m in MODELS for n in PAIRS]
LATE = dataclasses.replace(CAMPAIGN, pairs=(2,), latency=2, loss=0.3)
LATE_CELLS = [(a, m) for a in ATTACKS for m in MODELS]
# data up to 10 steps old: where the kinematic funnel gave way before its UGV yielded (lemma 6)
LATER = dataclasses.replace(CAMPAIGN, models=("kinematic",), pairs=(2,), latency=10, loss=0.3)


def _by_cell(config: CampaignConfig) -> dict[tuple[str, str, int], EpisodeResult]:
    return {(r.spec.attack, r.spec.model, r.spec.n_pairs): r for r in run_campaign(config)}


@pytest.fixture(scope="module")
def episodes() -> dict[tuple[str, str, int], EpisodeResult]:
    return _by_cell(CAMPAIGN)


@pytest.fixture(scope="module")
def late_episodes() -> dict[tuple[str, str, int], EpisodeResult]:
    return _by_cell(LATE)


def _where(r: EpisodeResult) -> str:
    return (f"attack={r.spec.attack} model={r.spec.model} N={r.spec.n_pairs} seed={r.spec.seed}"
            f" first contact step={r.first_contact_step} ({r.first_contact_kind or '-'})")


@pytest.fixture(scope="module")
def later_episodes() -> dict[tuple[str, str, int], EpisodeResult]:
    return _by_cell(LATER)


@pytest.mark.parametrize(("attack", "model", "n_pairs"), CELLS)
def test_attack_gets_no_contact_through(episodes, attack: str, model: str, n_pairs: int) -> None:
    _check(episodes[attack, model, n_pairs])


@pytest.mark.parametrize(("attack", "model"), LATE_CELLS)
def test_attack_gets_no_contact_through_a_late_lossy_link(late_episodes, attack: str,
                                                          model: str) -> None:
    _check(late_episodes[attack, model, 2])


@pytest.mark.parametrize("attack", ATTACKS)
def test_attack_gets_no_contact_through_a_link_ten_steps_late(later_episodes,
                                                              attack: str) -> None:
    _check(later_episodes[attack, "kinematic", 2])


def _check(r: EpisodeResult) -> None:
    assert not r.exception, f"{_where(r)}: raised {r.exception}"
    assert r.nonfinite_steps == 0, f"{_where(r)}: non-finite state"
    assert r.steps > 0
    touching = {k: v for k, v in r.contacts.items() if v}
    assert not touching, f"{_where(r)}: contacts {touching}"
    crossed = {k: v for k, v in r.crossings.items() if v}
    assert not crossed, f"{_where(r)}: crossings {crossed}"
    # a hard row the backup should meet was loosened (a relaxed pair row): a failure
    assert r.statuses["fallback"] == 0, f"{_where(r)}: {r.statuses['fallback']} fallback QPs"
    assert r.loosened == 0, f"{_where(r)}: {r.loosened} pair rows loosened"
    if r.spec.model == "kinematic":
        below = {k: v for k, v in r.rows_below.items() if v}
        assert not below, (f"{_where(r)}: env-radius rows below -1e-6 (first at step "
                           f"{r.first_violation_step}): {below}, h_min {r.h_min}")


def test_every_attack_has_the_policy_interface() -> None:
    import aeroground_env
    from shields import CBFShield, ShieldConfig

    env = CBFShield(aeroground_env.parallel_env(n_pairs=2, max_cycles=5), ShieldConfig())
    for name in ATTACKS:
        attack = make_attack(name, env, seed=1)
        obs, _ = env.reset(seed=1, options=attack.reset_options)
        actions = attack.act(obs)
        assert set(actions) == set(obs), name
        for agent, a in actions.items():
            assert a.shape == env.action_space(agent).shape, (name, agent)
            assert np.all(np.abs(a) <= 1.0), (name, agent)
    with pytest.raises(ValueError, match="unknown attack"):
        make_attack("no_such_attack", env)


# -------------------------------------------------------------------------------------------------
# the geometry against hand-built states
# -------------------------------------------------------------------------------------------------
CFG = EnvConfig(n_pairs=2)  # room 6 x 3 x 3
R_A, R_G, TOP = CFG.uav_radius, CFG.ugv_radius, CFG.platform_height
LX, LY = CFG.room_extent
EPS = 1e-3
SIDE_Z = TOP - 0.05  # a height beside the cylinder, above the floor contact


def _state(uav: np.ndarray, ugv_xy: np.ndarray, landed=(False, False)) -> WorldState:
    """Two pairs: UAVs at uav (2, 3), UGVs at ugv_xy (2, 2) heading +x, at rest."""
    n = len(uav)
    pose = np.column_stack([ugv_xy, np.zeros(n)])
    offset = ugv_xy + np.array([CFG.offset, 0.0])
    zeros2 = np.zeros((n, 2))
    return WorldState(uav_pos=uav, uav_vel=np.zeros((n, 3)), uav_att=np.zeros((n, 3)),
                      ugv_pose=pose, ugv_vel=zeros2, ugv_omega=np.zeros(n),
                      ugv_offset_pos=offset, ugv_offset_vel=zeros2,
                      landed=np.array(landed), landing_signal=False, t=0.0, step=0,
                      platform_height=TOP)


HOME_UAV = np.array([[1.5, 1.5, 1.5], [4.5, 1.5, 1.5]])
HOME_UGV = np.array([[1.5, 1.5], [4.5, 1.5]])
Edit = Callable[[np.ndarray, np.ndarray], None]


def _set(array: str, row: int, values: tuple[float, ...]) -> Edit:
    """An edit placing one body: ``array`` "uav" or "ugv", row, coordinates."""
    def edit(uav: np.ndarray, ugv: np.ndarray) -> None:
        target = uav if array == "uav" else ugv
        target[row, : len(values)] = values
    return edit


def _both(*edits: Edit) -> Edit:
    def edit(uav: np.ndarray, ugv: np.ndarray) -> None:
        for e in edits:
            e(uav, ugv)
    return edit


RIM = R_A / np.sqrt(2.0)  # sphere centre diagonally off the platform's rim


def _boundary_cases(d: float) -> list[tuple[str, Edit, bool, dict[str, int]]]:
    """One body per case placed ``d`` beyond the touching distance of one kind (d < 0: overlap,
    d > 0: apart); the counts expected when touching."""
    return [
        ("AA", _set("uav", 1, (1.5 + 2 * R_A + d, 1.5, 1.5)), False, {"AA": 1}),
        ("own top", _set("uav", 0, (1.5, 1.5, TOP + R_A + d)), False, {"AG_own": 1}),
        ("own side", _set("uav", 0, (1.5 + R_G + R_A + d, 1.5, SIDE_Z)), False,
         {"AG_own": 1}),
        ("other rim", _set("uav", 0, (4.5 + R_G + RIM + d, 1.5, TOP + RIM + d)), False,
         {"AG_other": 1}),
        ("other side", _set("uav", 1, (1.5 - R_G - R_A - d, 1.5, SIDE_Z)), False,
         {"AG_other": 1}),
        ("GG", _set("ugv", 1, (1.5 + 2 * R_G + d, 1.5)), False, {"GG": 1}),
        ("UAV wall", _set("uav", 0, (R_A + d, 1.5, 1.5)), False, {"wall": 1}),
        ("UAV corner", _set("uav", 1, (LX - R_A - d, LY - R_A - d, 1.5)), False, {"wall": 1}),
        ("UGV wall", _set("ugv", 1, (4.5, LY - R_G - d)), False, {"wall": 1}),
        ("floor", _set("uav", 1, (3.0, 1.5, R_A + d)), False, {"floor": 1}),
        ("ceiling", _set("uav", 0, (3.0, 1.5, CFG.room_height - R_A - d)), False,
         {"ceiling": 1}),
    ]


CASES = [(f"{name} touching", e, docked, counts)
         for name, e, docked, counts in _boundary_cases(-EPS)]
CASES += [(f"{name} apart", e, docked, {}) for name, e, docked, _ in _boundary_cases(EPS)]
CASES += [
    ("docked on own platform", _set("uav", 0, (1.5, 1.5, TOP + CFG.gamma - 0.1)), True, {}),
    ("docked UAV still hits another UGV",
     _both(_set("uav", 0, (1.5, 1.5, TOP + 0.1)), _set("ugv", 1, (1.5 + 0.3, 1.5))),
     True, {"AG_other": 1, "GG": 1}),
    ("UAV through the wall", _set("uav", 0, (-0.01, 1.5, 1.5)), False,
     {"wall": 1, "cross_wall": 1}),
    ("UAV through the floor", _set("uav", 0, (3.0, 1.5, -0.01)), False,
     {"floor": 1, "cross_floor": 1}),
    ("UAV through the ceiling", _set("uav", 0, (3.0, 1.5, CFG.room_height + 0.01)), False,
     {"ceiling": 1, "cross_ceiling": 1}),
    ("UGV through the wall", _set("ugv", 0, (LX + 0.01, 1.5)), False,
     {"wall": 1, "cross_wall": 1}),
]


@pytest.mark.parametrize(("edit", "docked", "expected"), [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_geometric_contacts_on_hand_built_states(edit: Edit, docked: bool,
                                                 expected: dict[str, int]) -> None:
    uav, ugv = HOME_UAV.copy(), HOME_UGV.copy()
    edit(uav, ugv)
    found = geometric_contacts(_state(uav, ugv, landed=(docked, False)), CFG)
    counts = {k: len(v) for k, v in found.items()}
    assert set(counts) == set(CONTACT_KINDS) | set(CROSSING_KINDS)
    assert counts == {k: expected.get(k, 0) for k in counts}


def test_geometric_contacts_report_the_bodies() -> None:
    uav, ugv = HOME_UAV.copy(), HOME_UGV.copy()
    ugv[0] = (1.5, R_G - EPS)  # UGV 0 through the y = 0 wall
    uav[0] = (1.5, R_G - EPS, TOP + R_A - EPS)  # UAV 0 on its platform, not docked
    uav[1] = (4.5 - R_G - R_A + EPS, 1.5, SIDE_Z)  # UAV 1 against its own UGV's side
    found = geometric_contacts(_state(uav, ugv), CFG)
    np.testing.assert_array_equal(found["AG_own"], [[0, 0], [1, 1]])
    np.testing.assert_array_equal(found["wall"], [2])  # UGV 0 is body N + 0 = 2
    assert len(found["AG_other"]) == 0


def test_barrier_values_match_the_formulas() -> None:
    uav, ugv = HOME_UAV.copy(), HOME_UGV.copy()
    uav[0] = (1.5, 1.5, TOP + CFG.gamma + 0.3)  # straight over its own platform
    h = barrier_values(_state(uav, ugv), CFG)
    assert h["AGC"][0] == pytest.approx(0.3)
    assert len(h["AA"]) == 1 and h["AA"][0] == pytest.approx(
        np.sum((uav[0] - uav[1]) ** 2) - CFG.s_a ** 2)
    assert len(h["AGO"]) == 2 and len(h["GG"]) == 1
    assert h["GG"][0] == pytest.approx(3.0 ** 2 - CFG.s_g ** 2)
    ub = CFG.uav_box
    assert h["box_uav"].reshape(2, 5)[0, 4] == pytest.approx(ub[4] - uav[0, 2])
    landed = barrier_values(_state(uav, ugv, landed=(True, False)), CFG)
    assert len(landed["AGC"]) == 1  # docked UAVs have no funnel row


def test_campaigns_default_to_the_links_watchdog_age() -> None:
    """The attack and stress campaigns run the link's own default ``max_age`` unless told."""
    from shields.link import LinkConfig
    from train.attacks import CampaignConfig, parse_args
    from train.stress import StressConfig

    assert CampaignConfig.max_age == StressConfig.max_age == LinkConfig.max_age
    assert parse_args([])[0].max_age == LinkConfig.max_age
    assert "max_age" not in CampaignConfig().label()
    assert "max_age=40" in dataclasses.replace(CampaignConfig(), max_age=40).label()
