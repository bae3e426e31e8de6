"""Stable-Baselines3's ``n_steps`` (n-step replay, SB3 >= 2.7) is refused by ForgERDQN on every SB3 version, with an
error that points to ForgER's own ``n_step``."""

import gymnasium as gym
import pytest

from sb3_forger import ForgERDQN


@pytest.mark.parametrize("n_steps", [3, 1])
def test_n_steps_is_refused_with_a_pointer_to_n_step(n_steps):
    with pytest.raises(ValueError) as info:
        ForgERDQN("MlpPolicy", "CartPole-v1", n_steps=n_steps)
    message = str(info.value)
    assert message.startswith(f"n_steps={n_steps} is Stable-Baselines3's n-step replay (NStepReplayBuffer, SB3 >= 2.7)")
    assert "pass ForgER's own n_step instead" in message
    assert "both the 1-step and the n-step targets" in message


def test_n_steps_is_refused_when_loading(tmp_path):
    model = ForgERDQN("MlpPolicy", "CartPole-v1", n_step=3, buffer_size=100)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=r"^n_steps=4 is Stable-Baselines3's n-step replay"):
        ForgERDQN.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"), n_steps=4)
    # without it the model loads with its own n_step
    assert ForgERDQN.load(tmp_path / "model.zip", env=gym.make("CartPole-v1")).n_step == 3
