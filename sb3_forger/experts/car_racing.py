"""A track-following, optionally noisy demonstrator for gymnasium's CarRacing, driven by privileged state."""

import math
from typing import Any, Dict, Optional

import gymnasium as gym
import numpy as np

from sb3_forger.common.checks import check_range

__all__ = ["CarRacingExpert", "car_racing_env_id"]

WHEELBASE = 162 * 0.02
"""Distance between the front and rear axles in metres (``car_dynamics.WHEELPOS`` times ``SIZE``)."""
REAR_AXLE = 82 * 0.02
"""Distance from the hull's origin back to the rear axle in metres."""


def car_racing_env_id() -> str:
    """
    Id of the newest CarRacing version registered in the installed gymnasium.

    gymnasium 0.29 registers ``CarRacing-v2``; gymnasium 1.x replaced it with ``CarRacing-v3``.

    :return: ``"CarRacing-v3"`` when it is registered, else ``"CarRacing-v2"``
    """
    return "CarRacing-v3" if "CarRacing-v3" in gym.registry else "CarRacing-v2"


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class CarRacingExpert:
    """
    CarRacing (continuous actions ``[steer, gas, brake]``): pure pursuit on the track's centre line with a
    curvature-based speed profile, optionally noisy.

    The expert ignores the pixel observation and reads the environment's own state, which the learning agent
    never sees: the centre line ``env.unwrapped.track`` and the car's hull (position, angle, velocity).

    - *Steering*: from the rear axle, aim at the centre-line point ``lookahead + lookahead_time * speed`` metres
      ahead of the nearest one; the pure-pursuit wheel angle ``atan(2 L sin(alpha) / d)`` (``L`` the wheelbase,
      ``alpha`` the bearing of the target in the car's frame, ``d`` its distance) times ``steer_gain``, clipped to
      ``[-1, 1]``. The car's forward direction is ``(-sin(angle), cos(angle))``; the environment turns the front
      wheels towards ``-steer`` radians (joint limit 0.4), so a positive ``steer`` turns right.
    - *Speed*: each tile's corner speed is ``sqrt(lateral_accel / curvature)`` (curvature smoothed over 3 tiles,
      capped at ``v_max``); the target speed is the lowest, over the next ``preview`` tiles, of that corner speed
      raised by what braking at ``decel`` sheds before reaching it. Gas ``gas`` below the target minus
      ``margin``, brake ``brake`` above it plus ``margin``, coast in between.

    With probability ``epsilon`` it returns a uniformly random action of the action box
    (``steer`` in ``[-1, 1]``, ``gas`` and ``brake`` in ``[0, 1]``) instead.

    Return over 10 episodes on ``CarRacing-v2`` (gymnasium 0.29.1, box2d 2.3.10, first reset seeded with 0, the
    following ones continuing the environment's random stream): **921.0 +- 6.7** (min 911.0, max 931.8); every
    episode visits all the tiles (100%) and completes the lap in 682 to 890 steps (789.5 on average), before the
    1000-step limit. Measured with::

        python -c "import gymnasium as gym
        from sb3_forger.experts import CarRacingExpert, evaluate_expert
        env = gym.make('CarRacing-v2')
        print(evaluate_expert(CarRacingExpert(env), env, n_episodes=10, seed=0))"

    With the noise of :class:`sb3_forger.experts.noise.NoisyExpert` (``"epsilon"``, 3 episodes per level, first reset
    seeded with 1): level 0.05 gives 825.5 (677 .. 916), 0.15 488.2 (307 .. 689), 0.3 215.5 (149 .. 256) and
    0.6 -25.1 (-38 .. -13). Random actions often brake hard, so the return falls quickly with the noise level.

    :param env: The CarRacing environment (wrapped or not, ``continuous=True``) whose track and car it reads.
    :param epsilon: Probability, in ``[0, 1]``, of a uniformly random action instead of the controller's.
    :param seed: Seed of the numpy Generator that draws the random actions.
    :param lookahead: Look-ahead distance at rest, in metres.
    :param lookahead_time: Extra look-ahead per m/s of speed, in seconds.
    :param steer_gain: Gain from the pure-pursuit wheel angle (radians) to the ``steer`` action.
    :param lateral_accel: Lateral acceleration allowed in corners (m/s^2), which sets the corner speeds.
    :param decel: Deceleration assumed when planning braking before a corner (m/s^2).
    :param v_max: Highest target speed (m/s).
    :param gas: Gas applied below the target speed.
    :param brake: Brake applied above it (below 0.9, which would lock the wheels).
    :param margin: Half-width of the coasting band around the target speed (m/s).
    :param preview: Number of tiles ahead the speed profile looks at.
    :param off_road_distance: Distance from the centre line (m) beyond which the car is off the road (the road's
        half-width is 6.7 m); there the target speed is at most ``off_road_speed`` and the gas ``off_road_gas``,
        because full gas on grass spins the rear wheels and the car circles instead of coming back.
    :param off_road_speed: Highest target speed off the road (m/s).
    :param off_road_gas: Gas applied off the road.
    """

    ENV_ID = "CarRacing-v2"
    MEAN_RETURN = 921.0
    STD_RETURN = 6.7

    def __init__(
        self,
        env: gym.Env,
        epsilon: float = 0.0,
        seed: Optional[int] = None,
        lookahead: float = 8.0,
        lookahead_time: float = 0.15,
        steer_gain: float = 2.5,
        lateral_accel: float = 150.0,
        decel: float = 100.0,
        v_max: float = 90.0,
        gas: float = 1.0,
        brake: float = 0.4,
        margin: float = 2.0,
        preview: int = 40,
        off_road_distance: float = 7.0,
        off_road_speed: float = 20.0,
        off_road_gas: float = 0.2,
    ) -> None:
        check_range("epsilon", epsilon, 0.0, 1.0, "a number in [0, 1] (the share of random actions)")
        if not (hasattr(env.unwrapped, "car") and hasattr(env.unwrapped, "lap_complete_percent")):
            raise TypeError(f"CarRacingExpert needs a CarRacing environment, got {env}")
        if not getattr(env.unwrapped, "continuous", True):
            raise ValueError("CarRacingExpert acts in the continuous action space: make the env with continuous=True")
        self.env = env
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.lookahead = float(lookahead)
        self.lookahead_time = float(lookahead_time)
        self.steer_gain = float(steer_gain)
        self.lateral_accel = float(lateral_accel)
        self.decel = float(decel)
        self.v_max = float(v_max)
        self.gas_level = float(gas)
        self.brake_level = float(brake)
        self.margin = float(margin)
        self.preview = int(preview)
        self.off_road_distance = float(off_road_distance)
        self.off_road_speed = float(off_road_speed)
        self.off_road_gas = float(off_road_gas)
        self._track: Any = None
        self._points = np.zeros((0, 2))
        self._v_corner = np.zeros(0)
        self._step = 1.0
        self.last_state: Dict[str, float] = {}
        """Diagnostics of the last controller step: nearest tile, cross-track distance, speed, target speed."""

    def seed(self, seed: Optional[int] = None) -> None:
        """
        Re-seed the Generator that draws the random actions.

        :param seed: The new seed.
        """
        self.rng = np.random.default_rng(seed)

    def _update_track(self, track: Any) -> None:
        # A new episode builds a new track list: holding on to it makes the identity check safe.
        if track is self._track and len(track) == len(self._points):
            return
        self._track = track
        points = np.array([(t[2], t[3]) for t in track], dtype=np.float64)
        self._points = points
        diffs = np.roll(points, -1, axis=0) - points
        self._step = float(np.mean(np.hypot(diffs[:, 0], diffs[:, 1])))
        headings = np.arctan2(diffs[:, 1], diffs[:, 0])
        turn = np.abs((np.roll(headings, -1) - headings + np.pi) % (2 * np.pi) - np.pi)
        # Curvature smoothed over 3 tiles (a corner's radius), then the fastest speed it allows.
        smooth = (np.roll(turn, 1) + turn + np.roll(turn, -1)) / 3.0
        curvature = smooth / self._step
        self._v_corner = np.minimum(self.v_max, np.sqrt(self.lateral_accel / np.maximum(curvature, 1e-6)))

    def control(self) -> np.ndarray:
        """
        The noiseless controller's action, from the environment's track and car state.

        :return: ``[steer, gas, brake]`` as float32.
        """
        car_env: Any = self.env.unwrapped
        car = car_env.car
        self._update_track(car_env.track)
        hull = car.hull
        angle = hull.angle
        forward = np.array([-math.sin(angle), math.cos(angle)])
        pos = np.array([hull.position[0], hull.position[1]])
        rear = pos - REAR_AXLE * forward
        vel = np.array([hull.linearVelocity[0], hull.linearVelocity[1]])
        speed = float(np.hypot(*vel))
        n = len(self._points)
        dists = np.sum((self._points - pos) ** 2, axis=1)
        nearest = int(np.argmin(dists))
        # Pure pursuit from the rear axle to the centre line, look-ahead distance growing with speed.
        ld = self.lookahead + self.lookahead_time * speed
        k = max(1, int(round(ld / self._step)))
        target = self._points[(nearest + k) % n]
        to_target = target - rear
        ld_actual = max(1.0, float(np.hypot(*to_target)))
        heading = math.atan2(forward[1], forward[0])
        alpha = _wrap(math.atan2(to_target[1], to_target[0]) - heading)
        delta = math.atan(2.0 * WHEELBASE * math.sin(alpha) / ld_actual)
        steer = float(np.clip(-self.steer_gain * delta, -1.0, 1.0))
        # Speed: the slowest of the upcoming corners' speeds, each raised by what braking can shed before it.
        ahead = np.arange(self.preview)
        v_corner = self._v_corner[(nearest + ahead) % n]
        v_target = float(np.min(np.sqrt(v_corner**2 + 2.0 * self.decel * np.maximum(ahead - 1, 0) * self._step)))
        cross_track = math.sqrt(float(dists[nearest]))
        gas_level = self.gas_level
        if cross_track > self.off_road_distance:
            # Off the road (after noise): the grass has little grip, so come back slowly and gently.
            v_target, gas_level = min(v_target, self.off_road_speed), self.off_road_gas
        gas, brake = 0.0, 0.0
        if speed < v_target - self.margin:
            gas = gas_level
        elif speed > v_target + self.margin:
            brake = self.brake_level
        self.last_state = {
            "nearest": float(nearest),
            "cross_track": cross_track,
            "speed": speed,
            "target_speed": v_target,
        }
        return np.array([steer, gas, brake], dtype=np.float32)

    def __call__(self, obs: Any) -> np.ndarray:
        """
        Choose an action (the observation is ignored: the expert reads the environment's state).

        :param obs: The pixel observation (unused).
        :return: A float32 array ``[steer, gas, brake]`` in the action box.
        """
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            return np.array(
                [self.rng.uniform(-1.0, 1.0), self.rng.uniform(0.0, 1.0), self.rng.uniform(0.0, 1.0)], dtype=np.float32
            )
        return self.control()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(epsilon={self.epsilon})"
