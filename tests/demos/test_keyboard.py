"""Keyboard demo recording, driven headless by synthetic pygame key events."""

import os

os.environ["SDL_VIDEODRIVER"] = "dummy"
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import signal  # noqa: E402

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402, F401  (registers highway-fast-v0)
import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402

from tiebreak.demos.keyboard import (  # noqa: E402
    FASTER,
    IDLE,
    KEY_ACTIONS,
    LANE_LEFT,
    LANE_RIGHT,
    META_ACTIONS,
    SLOWER,
    KeyboardRecorder,
    RecordResult,
    action_from_keys,
    record_keyboard,
)

PYGAME_EVENT_GET = pygame.event.get
DURATION = 4  # decisions per episode (policy_frequency 1) unless the car crashes


class ActionLog(gym.Wrapper):
    """Remembers every action passed to ``step`` (to check the env really got them)."""

    def __init__(self, env, features: bool = False):
        super().__init__(env)
        self.actions: list[int] = []
        self.features = features

    def _info(self, info, t):
        if self.features:
            info = {**info, "features": np.array([t, 2.0 * t, 1.0])}
        return info

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._t = 0
        return obs, self._info(info, 0)

    def step(self, action):
        self.actions.append(int(action))
        obs, r, te, tr, info = self.env.step(action)
        self._t += 1
        return obs, r, te, tr, self._info(info, self._t)


def make_env(features: bool = False) -> ActionLog:
    env = gym.make("highway-fast-v0", render_mode="human", config={"duration": DURATION})
    return ActionLog(env, features)


@pytest.fixture
def env():
    e = make_env()
    yield e
    e.close()


def post(key: int, up: bool = True) -> None:
    pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=key))
    if up:
        pygame.event.post(pygame.event.Event(pygame.KEYUP, key=key))


def record(env, n, seed=0, hook=None, **kw):
    episodes: list[dict] = []
    res = record_keyboard(env, n, seed, episodes.append, decision_interval_s=0,
                          step_hook=hook, **kw)
    return res, episodes


def check_episode(ep: dict, seed: int) -> int:
    T = len(ep["actions"])
    assert 1 <= T <= DURATION
    assert ep["actions"].dtype == np.int64 and ep["actions"].shape == (T,)
    assert ep["rewards"].shape == (T,) and np.issubdtype(ep["rewards"].dtype, np.floating)
    assert ep["obs"].dtype == np.float32 and ep["obs"].shape[0] == T + 1
    assert bool(ep["terminated"]) or bool(ep["truncated"])
    assert int(ep["seed"]) == seed
    assert ep["collision"].dtype == bool
    if ep["collision"]:
        assert ep["terminated"]
    return T


# -- the key mapping ---------------------------------------------------------------------


def test_key_mapping_matches_highway_meta_actions():
    from highway_env.envs.common.action import DiscreteMetaAction

    assert DiscreteMetaAction.ACTIONS_ALL == META_ACTIONS
    assert KEY_ACTIONS == {pygame.K_UP: FASTER, pygame.K_DOWN: SLOWER,
                           pygame.K_LEFT: LANE_LEFT, pygame.K_RIGHT: LANE_RIGHT}


def test_action_from_keys():
    assert action_from_keys(set(), []) == IDLE
    assert action_from_keys({pygame.K_UP}, []) == FASTER
    assert action_from_keys(set(), [pygame.K_LEFT]) == LANE_LEFT  # tapped and released
    assert action_from_keys(set(), [pygame.K_UP, pygame.K_RIGHT]) == LANE_RIGHT  # last wins
    assert action_from_keys({pygame.K_UP}, [pygame.K_DOWN]) == SLOWER  # fresh press wins
    assert action_from_keys({pygame.K_UP, pygame.K_LEFT}, []) == LANE_LEFT  # lanes first
    assert action_from_keys({pygame.K_a}, [pygame.K_SPACE]) == IDLE  # unmapped ignored


def test_left_lane_is_up_on_screen(env):
    """Documented orientation: LANE_LEFT lowers the lane index = smaller y = higher on screen."""
    env.reset(seed=0)
    car = env.unwrapped.vehicle
    lane, y = car.lane_index[2], car.position[1]
    assert lane > 0  # seed 0 starts in the bottom (right-most) lane
    env.step(LANE_LEFT)
    env.step(IDLE)
    assert car.lane_index[2] == lane - 1 and car.position[1] < y


# -- driving -----------------------------------------------------------------------------


def test_up_tapped_every_step_records_faster(env):
    lanes = []

    def hook(ep, t):
        lanes.append(env.unwrapped.vehicle.lane_index[2])
        post(pygame.K_UP)  # pressed and released before the decision is taken

    res, eps = record(env, 1, hook=hook)
    assert res == RecordResult(1, False)
    assert len(eps) == 1
    T = check_episode(eps[0], 0)
    assert eps[0]["actions"].tolist() == [FASTER] * T
    assert env.actions == [FASTER] * T  # passed into env.step
    # highway-env's own handler (Up = LANE_LEFT) never saw the key: no lane change
    assert len(set(lanes)) == 1
    assert pygame.event.get is PYGAME_EVENT_GET  # the event tap is removed


def test_no_key_records_idle(env):
    res, eps = record(env, 1)
    T = check_episode(eps[0], 0)
    assert res.n_episodes == 1 and not res.quit_early
    assert eps[0]["actions"].tolist() == [IDLE] * T == env.actions


def test_held_left_then_released(env):
    def hook(ep, t):
        if t == 0:
            post(pygame.K_LEFT, up=False)  # held across decisions
        if t == 2:
            pygame.event.post(pygame.event.Event(pygame.KEYUP, key=pygame.K_LEFT))

    _, eps = record(env, 1, hook=hook)
    acts = eps[0]["actions"].tolist()
    assert len(acts) >= 3
    assert acts[:2] == [LANE_LEFT, LANE_LEFT] and set(acts[2:]) == {IDLE}


def test_two_episodes_delivered_with_consistent_shapes():
    env = make_env(features=True)
    try:
        calls = []
        res, eps = record(env, 2, seed=7, hook=lambda ep, t: calls.append((ep, t)))
        assert res == RecordResult(2, False)
        assert len(eps) == 2
        for i, ep in enumerate(eps):
            T = check_episode(ep, 7 + i)
            assert ep["obs"].shape[1:] == eps[0]["obs"].shape[1:]
            assert ep["infos_features"].shape == (T + 1, 3)
            assert ep["infos_features"][:, 0].tolist() == list(range(T + 1))
            assert [t for e, t in calls if e == i] == list(range(T))
        # episode i was reset with seed + i
        obs8, _ = env.reset(seed=8)
        np.testing.assert_array_equal(eps[1]["obs"][0], obs8)
    finally:
        env.close()


def test_no_features_key_without_info_features(env):
    _, eps = record(env, 1)
    assert "infos_features" not in eps[0]


# -- quitting ----------------------------------------------------------------------------


def _quit_mid_episode_2(env, action):
    delivered: list[dict] = []

    def hook(ep, t):
        if ep == 1 and t == 1:
            action()

    res = KeyboardRecorder(env, decision_interval_s=0, step_hook=hook).record(
        3, 5, delivered.append)
    assert len(delivered) == 1 and int(delivered[0]["seed"]) == 5
    check_episode(delivered[0], 5)
    assert res.n_episodes == 1 and res.quit_early and res.dropped_steps == 1
    assert pygame.event.get is PYGAME_EVENT_GET  # the event tap is removed
    return res


@pytest.mark.parametrize("how, reason", [
    (lambda: pygame.event.post(pygame.event.Event(pygame.QUIT)), "window closed"),
    (lambda: post(pygame.K_ESCAPE), "escape"),
    (lambda: post(pygame.K_q), "q"),
    (lambda: pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_c,
                                                  mod=pygame.KMOD_LCTRL)), "ctrl-c"),
])
def test_quit_mid_episode_drops_only_the_unfinished_one(env, how, reason):
    res = _quit_mid_episode_2(env, how)
    assert res.reason == reason
    assert env.unwrapped.viewer is not None  # QUIT never reached highway-env (it would close)


def test_keyboard_interrupt_mid_episode(env):
    def boom():
        raise KeyboardInterrupt

    assert _quit_mid_episode_2(env, boom).reason == "interrupt"


def test_ctrl_c_while_saving_is_deferred(env):
    # a suite started in the background inherits SIGINT ignored: Python's handler, as in a shell
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    saved = []

    def save(ep):
        os.kill(os.getpid(), signal.SIGINT)  # arrives mid-save
        saved.append(ep)  # ... but the save still completes

    try:
        res = record_keyboard(env, 3, 0, save, decision_interval_s=0)
        handler = signal.getsignal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(saved) == 1
    assert res == RecordResult(1, True, "interrupt", 0)
    assert handler is signal.default_int_handler


def test_zero_episodes_and_bad_env(env):
    assert record(env, 0) == (RecordResult(0, False), [])
    cont = gym.make("highway-fast-v0", config={"action": {"type": "ContinuousAction"}})
    with pytest.raises(ValueError, match="meta-actions"):
        KeyboardRecorder(cont)
    cont.close()


def test_decision_interval_paces_real_time(env):
    import time

    start = time.monotonic()
    episodes: list[dict] = []
    rec = KeyboardRecorder(env, decision_interval_s=0.05, fps=100)
    rec.record(1, 0, episodes.append)
    T = len(episodes[0]["actions"])
    assert time.monotonic() - start >= 0.05 * T * 0.9
    assert KeyboardRecorder(env).decision_interval_s == 1.0  # 1 / policy_frequency


def test_record_keyboard_without_a_display_is_one_line_and_writes_nothing(tmp_path,
                                                                         monkeypatch):
    """Without a display SDL would open no window and read no key: refused in one line, exit
    2, before the keyboard folder exists (no all-IDLE crash episode is recorded)."""
    from tests.conftest import one_line_error, run_cli

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(var, raising=False)
    proc = run_cli("record-keyboard", "env=highway", f"artifacts.root={tmp_path}",
                   cwd=tmp_path)
    one_line_error(proc, 2, "record-keyboard needs a display")
    assert not (tmp_path / "keyboard").exists()
