"""Record human demonstrations by driving a highway-env car with the arrow keys.

``tiebreak record-keyboard`` opens the environment's pygame window and lets a person choose
highway-env's discrete meta-actions with the keyboard; every decision is passed to
``env.step(action)`` and recorded.

highway-env's own ``manual_control`` option is deliberately *not* used: with it the env
ignores the action handed to ``step()`` and never reports which key was pressed
(HighwayEnv issue #358), so nothing could be recorded. Instead this module reads the keys
itself and drives the env like any agent would.

Keys (:data:`KEY_ACTIONS`)::

    Up     FASTER        Left   LANE_LEFT   (the car moves UP on screen)
    Down   SLOWER        Right  LANE_RIGHT  (the car moves DOWN on screen)
    no key IDLE          Esc, Q, Ctrl+C or closing the window: stop recording

Screen orientation: highway-env draws the road horizontally, traffic flowing left to right,
lanes stacked vertically with lane 0 at the top (world ``y`` grows downwards on screen, as
pygame's does). ``LANE_LEFT`` moves to lane index - 1, i.e. to the driver's left, which is
*up* on screen; ``LANE_RIGHT`` is down. The Left/Right arrows are kept for the lane changes
anyway (they name the driver's left/right), unlike highway-env's built-in handler, which uses
Up/Down for lanes and Right/Left for faster/slower.

How keys become actions: the recorder tracks held keys itself from ``KEYDOWN``/``KEYUP``
events (``pygame.key.get_pressed()`` is not updated by synthetic events, e.g. under
``SDL_VIDEODRIVER=dummy``), and also remembers every key pressed since the previous decision,
so a tap that is pressed and released within one decision step still counts for that step
(:func:`action_from_keys`).

Events are intercepted: while recording, ``pygame.event.get`` is wrapped so that key and quit
events reach only the recorder. Otherwise highway-env's viewer, which calls
``pygame.event.get()`` on every rendered frame (also inside ``step()``), would swallow them,
apply its own key mapping directly to the vehicle, and close the env on ``QUIT``. Other
events (e.g. the viewer's zoom keys) pass through unchanged.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402

LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = 0, 1, 2, 3, 4
META_ACTIONS: dict[int, str] = {LANE_LEFT: "LANE_LEFT", IDLE: "IDLE", LANE_RIGHT: "LANE_RIGHT",
                                FASTER: "FASTER", SLOWER: "SLOWER"}
"""highway-env's ``DiscreteMetaAction.ACTIONS_ALL``: action index -> name."""

KEY_ACTIONS: dict[int, int] = {
    pygame.K_UP: FASTER,
    pygame.K_DOWN: SLOWER,
    pygame.K_LEFT: LANE_LEFT,   # driver's left = up on screen
    pygame.K_RIGHT: LANE_RIGHT,  # driver's right = down on screen
}
"""pygame key code -> meta-action index. No mapped key means :data:`IDLE`."""

HELD_PRIORITY: tuple[int, ...] = (pygame.K_LEFT, pygame.K_RIGHT, pygame.K_UP, pygame.K_DOWN)
"""Which held key wins when several are held and none was newly pressed this step."""

QUIT_KEYS: dict[int, str] = {pygame.K_ESCAPE: "escape", pygame.K_q: "q"}
"""Keys that stop recording, with the :attr:`RecordResult.reason` they give."""

HELP_TEXT = ("Drive with the arrow keys: Up = faster, Down = slower, Left = lane left (up on "
             "screen), Right = lane right (down on screen), no key = idle. Esc, Q, Ctrl+C or "
             "closing the window stops; finished episodes are kept, the current one is dropped.")

_FOCUS_LOST = getattr(pygame, "WINDOWFOCUSLOST", None)


def action_from_keys(held: Iterable[int], pressed_this_step: Iterable[int]) -> int:
    """The meta-action for one decision step.

    Args:
        held: keys currently held down (tracked from ``KEYDOWN``/``KEYUP`` events).
        pressed_this_step: keys that went down since the previous decision, in order; they may
            already have been released again (a quick tap still counts).

    Returns:
        The action of the *last* mapped key pressed this step if there is one; otherwise the
        action of a held mapped key (lane changes before speed changes, see
        :data:`HELD_PRIORITY`); otherwise :data:`IDLE`. Unmapped keys are ignored.
    """
    for key in reversed(list(pressed_this_step)):
        if key in KEY_ACTIONS:
            return KEY_ACTIONS[key]
    held = set(held)
    for key in HELD_PRIORITY:
        if key in held:
            return KEY_ACTIONS[key]
    return IDLE


@dataclass(frozen=True)
class RecordResult:
    """What :meth:`KeyboardRecorder.record` did."""

    n_episodes: int
    """Finished episodes handed to ``on_episode`` (all of them saved by the caller)."""
    quit_early: bool
    """True when the user stopped before ``n_episodes`` were recorded."""
    reason: str | None = None
    """Why recording stopped early: ``"window closed"``, ``"escape"``, ``"q"``, ``"ctrl-c"``
    (Ctrl+C in the window) or ``"interrupt"`` (``KeyboardInterrupt``); None if it did not."""
    dropped_steps: int = 0
    """Steps of the unfinished episode that were discarded when quitting."""


class _Quit(Exception):
    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class _EventTap:
    """Wraps ``pygame.event.get`` so that key/quit events are kept for the recorder."""

    def __init__(self) -> None:
        self._orig: Callable[..., list] | None = None
        self._stash: list = []

    @staticmethod
    def _ours(event: Any) -> bool:
        if event.type == pygame.QUIT:
            return True
        if event.type in (pygame.KEYDOWN, pygame.KEYUP):
            key = getattr(event, "key", None)
            return key in KEY_ACTIONS or key in QUIT_KEYS or key == pygame.K_c
        return event.type == _FOCUS_LOST

    def _get(self, *args: Any, **kwargs: Any) -> list:
        assert self._orig is not None
        keep = []
        for event in self._orig(*args, **kwargs):
            (self._stash if self._ours(event) else keep).append(event)
        return keep

    def __enter__(self) -> _EventTap:
        self._orig = pygame.event.get
        pygame.event.get = self._get
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._orig is not None:
            pygame.event.get = self._orig
            self._orig = None

    def drain(self) -> list:
        """Every event stashed from other callers plus those now in the queue, in order."""
        assert self._orig is not None
        try:
            fresh = self._orig()
        except pygame.error as err:  # pygame.quit() was called: the window is gone
            raise _Quit("window closed") from err
        events, self._stash = self._stash + fresh, []
        return events


class _DeferSigint:
    """Hold back Ctrl-C (SIGINT) while the caller saves an episode; re-raise afterwards."""

    def __init__(self) -> None:
        self.caught = False
        self._old: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        self.caught = True

    def __enter__(self) -> _DeferSigint:
        if threading.current_thread() is threading.main_thread() \
                and callable(signal.getsignal(signal.SIGINT)):  # not SIG_IGN / SIG_DFL / None
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


class KeyboardRecorder:
    """Let a person drive ``env`` with the keyboard and record each finished episode.

    Args:
        env: a gymnasium env created by the caller with highway-env's discrete meta-actions
            (``Discrete(5)``, indices as in :data:`META_ACTIONS`), e.g.
            ``gymnasium.make("highway-fast-v0", render_mode="human")``. Its ``render()``
            should draw into a pygame window (``"human"``; ``"rgb_array"`` also works, it is
            just not shown). It is rendered once per decision and then at ``fps`` while
            waiting; it is never closed here (the caller owns it). With highway-env, setting
            ``config["real_time_rendering"] = True`` animates each step in real time, which
            then counts towards ``decision_interval_s``.
        decision_interval_s: real-time seconds per decision: after each decision, keys are
            collected (and the frame redrawn) until this long has passed since the previous
            decision, time spent in ``env.step()`` included. None means
            ``1 / env.unwrapped.config["policy_frequency"]`` when the env has one, else 1 s.
            0 makes it read the pending events once and decide at once (tests).
        fps: redraw rate while waiting within a decision interval.
        step_hook: ``step_hook(episode, t)`` called at the start of decision ``t`` (0-based) of
            episode ``episode`` (0-based), before that step's keys are read; for tests, e.g.
            posting synthetic key events or raising ``KeyboardInterrupt``.
    """

    def __init__(self, env: Any, *, decision_interval_s: float | None = None,
                 fps: float = 15.0, step_hook: Callable[[int, int], None] | None = None
                 ) -> None:
        self.env = env
        _check_action_space(env)
        if decision_interval_s is None:
            cfg = getattr(getattr(env, "unwrapped", env), "config", None) or {}
            freq = cfg.get("policy_frequency") if isinstance(cfg, dict) else None
            decision_interval_s = 1.0 / float(freq) if freq else 1.0
        if decision_interval_s < 0 or fps <= 0:
            raise ValueError("decision_interval_s must be >= 0 and fps > 0")
        self.decision_interval_s = float(decision_interval_s)
        self.frame_s = 1.0 / float(fps)
        self.step_hook = step_hook
        self.held: set[int] = set()
        self._pressed: list[int] = []
        self._tap: _EventTap | None = None
        self._last_decision = 0.0
        self._steps_taken = 0

    def record(self, n_episodes: int, seed: int, on_episode: Callable[[dict], None]
               ) -> RecordResult:
        """Drive ``n_episodes`` episodes; episode ``i`` is reset with ``seed + i``.

        ``on_episode(episode)`` is called right after each episode ends (terminated or
        truncated), before the next one starts, so the caller can save it at once. The dict
        holds numpy arrays (``T`` = decisions taken)::

            actions         int64   [T]         meta-action indices passed to env.step
            rewards         float64 [T]
            obs             float32 [T+1, ...]  observations o_0 .. o_T (reset obs first)
            terminated      bool    []          last step's flag
            truncated       bool    []
            seed            int64   []          the reset seed (seed + i)
            collision       bool    []          any step's info "crashed" or "collision"
            infos_features  float64 [T+1, F]    info["features"] (flattened) of the reset
                                                and every step; only present if every
                                                info had it

        Quitting (window closed, Esc, Q, Ctrl+C in the window, or ``KeyboardInterrupt``)
        stops at once: every finished episode has already been delivered, the unfinished one
        is dropped. A Ctrl-C arriving while ``on_episode`` runs is held back until it
        returns (that episode counts), then stops recording.

        Returns:
            :class:`RecordResult` with the number of delivered episodes and whether and why
            the user quit early.
        """
        if n_episodes < 0:
            raise ValueError(f"n_episodes must be >= 0, got {n_episodes}")
        if n_episodes == 0:
            return RecordResult(0, False)
        _ensure_display()
        done = 0
        self.held.clear()
        self._pressed = []
        self._steps_taken = 0
        try:
            with _EventTap() as self._tap:
                for i in range(n_episodes):
                    episode = self._play_episode(i, int(seed) + i)
                    with _DeferSigint() as defer:
                        on_episode(episode)
                    done += 1
                    if defer.caught:
                        raise KeyboardInterrupt
        except _Quit as q:
            return RecordResult(done, True, q.reason, self._steps_taken)
        except KeyboardInterrupt:
            early = done < n_episodes
            return RecordResult(done, early, "interrupt" if early else None, self._steps_taken)
        finally:
            self._tap = None
        return RecordResult(done, False)

    # -- internals ---------------------------------------------------------------------

    def _play_episode(self, index: int, seed: int) -> dict[str, np.ndarray]:
        env = self.env
        self._steps_taken = 0
        obs, info = env.reset(seed=seed)
        if pygame.display.get_init():
            pygame.display.set_caption(f"tiebreak: driving demo {index + 1} "
                                       "(arrows drive, Esc/Q quits)")
        observations = [np.asarray(obs, dtype=np.float32)]
        infos = [info]
        actions: list[int] = []
        rewards: list[float] = []
        self._last_decision = time.monotonic()
        while True:
            action = self._decide(index, len(actions))
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(action)
            rewards.append(float(reward))
            observations.append(np.asarray(obs, dtype=np.float32))
            infos.append(info)
            self._steps_taken = len(actions)
            if terminated or truncated:
                break
        self._steps_taken = 0
        ep: dict[str, np.ndarray] = {
            "actions": np.asarray(actions, dtype=np.int64),
            "rewards": np.asarray(rewards, dtype=np.float64),
            "obs": np.stack(observations),
            "terminated": np.asarray(bool(terminated)),
            "truncated": np.asarray(bool(truncated)),
            "seed": np.asarray(seed, dtype=np.int64),
            "collision": np.asarray(any(bool(inf.get("crashed") or inf.get("collision"))
                                        for inf in infos[1:])),
        }
        feats = [inf.get("features") for inf in infos]
        if all(f is not None for f in feats):
            ep["infos_features"] = np.stack([np.asarray(f, dtype=np.float64).ravel()
                                             for f in feats])
        return ep

    def _decide(self, episode: int, t: int) -> int:
        """Collect keys for one decision interval and turn them into an action."""
        if self.step_hook is not None:
            self.step_hook(episode, t)
        self._render()
        self._absorb()
        deadline = self._last_decision + self.decision_interval_s
        while (now := time.monotonic()) < deadline:
            time.sleep(min(self.frame_s, deadline - now))
            self._render()
            self._absorb()
        action = action_from_keys(self.held, self._pressed)
        self._pressed = []
        self._last_decision = time.monotonic()
        return action

    def _render(self) -> None:
        if getattr(self.env, "render_mode", None) is not None:
            self.env.render()

    def _absorb(self) -> None:
        """Update held/pressed keys from pending events; raise :class:`_Quit` on a quit."""
        assert self._tap is not None
        for event in self._tap.drain():
            if event.type == pygame.QUIT:
                raise _Quit("window closed")
            if event.type == _FOCUS_LOST:
                self.held.clear()  # KEYUPs are not delivered to an unfocused window
                continue
            key = getattr(event, "key", None)
            if event.type == pygame.KEYDOWN:
                if key in QUIT_KEYS:
                    raise _Quit(QUIT_KEYS[key])
                if key == pygame.K_c and getattr(event, "mod", 0) & pygame.KMOD_CTRL:
                    raise _Quit("ctrl-c")
                if key in KEY_ACTIONS:
                    self.held.add(key)
                    self._pressed.append(key)
            elif event.type == pygame.KEYUP:
                self.held.discard(key)


def record_keyboard(env: Any, n_episodes: int, seed: int, on_episode: Callable[[dict], None],
                    *, decision_interval_s: float | None = None, fps: float = 15.0,
                    step_hook: Callable[[int, int], None] | None = None) -> RecordResult:
    """Shorthand for ``KeyboardRecorder(env, ...).record(n_episodes, seed, on_episode)``."""
    return KeyboardRecorder(env, decision_interval_s=decision_interval_s, fps=fps,
                            step_hook=step_hook).record(n_episodes, seed, on_episode)


def _check_action_space(env: Any) -> None:
    space = env.action_space
    if getattr(space, "n", None) != len(META_ACTIONS):
        raise ValueError(f"keyboard driving needs highway-env's 5 discrete meta-actions, "
                         f"got action space {space}")
    action_type = getattr(getattr(env, "unwrapped", env), "action_type", None)
    names = getattr(action_type, "actions", None)
    if isinstance(names, dict) and dict(names) != META_ACTIONS:
        raise ValueError(f"unexpected meta-action indices {names}; expected {META_ACTIONS}")


def no_display() -> bool:
    """Whether no display is there to read keys from: on Linux neither ``DISPLAY`` nor
    ``WAYLAND_DISPLAY`` is set and ``SDL_VIDEODRIVER`` names no driver (``dummy`` is how
    headless tests ask for a window that reads injected events)."""
    import os
    import sys

    if not sys.platform.startswith("linux") or os.environ.get("SDL_VIDEODRIVER"):
        return False
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _ensure_display() -> None:
    """Initialise pygame's display (and so its event queue) if the env has not yet."""
    if not pygame.display.get_init():
        try:
            pygame.display.init()
        except pygame.error as err:
            raise RuntimeError(f"cannot open a pygame display for keyboard driving ({err}); "
                               "is a display available? (headless: SDL_VIDEODRIVER=dummy)"
                               ) from err
