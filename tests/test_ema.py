"""The average of the denoiser's weights (config.ema_decay): how it moves, that PAD acts with it once it
has been updated, that it is saved, resumed and restarted on another dataset."""

from __future__ import annotations

import pytest
import torch
from conftest import dataset_meta_like, observation, randomize, tiny_config
from torch import nn

from lerobot_pad import PadConfig, PadPolicy
from lerobot_pad.model.ema import DenoiserEma, ema_decay_at


def test_the_decay_warms_up_to_its_ceiling():
    assert ema_decay_at(0.999, 1) == pytest.approx(2 / 11)
    assert ema_decay_at(0.999, 890) == pytest.approx(0.99)
    assert ema_decay_at(0.999, 100_000) == 0.999
    assert ema_decay_at(0.5, 100) == 0.5


def test_the_average_copies_first_then_moves_by_one_minus_the_decay():
    model = nn.Linear(3, 2)
    ema = DenoiserEma(model, decay=0.9)
    assert not ema.started
    ema.update_parameters(model)  # the first update copies
    torch.testing.assert_close(ema.module.weight, model.weight)
    before = model.weight.detach().clone()
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update_parameters(model)
    step = 1 - ema_decay_at(0.9, 1)
    torch.testing.assert_close(ema.module.weight, before + step)
    assert ema.started and not any(p.requires_grad for p in ema.parameters())
    ema.restart()
    ema.update_parameters(model)
    torch.testing.assert_close(ema.module.weight, model.weight)  # copied again


def test_bad_decay_is_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"ema_decay must be in \[0, 1\).*0 turns the average off"):
        PadConfig(ema_decay=1.0)


def _actions(policy: PadPolicy, obs: dict) -> torch.Tensor:
    torch.manual_seed(3)
    return policy.predict(obs).poses


def test_pad_acts_with_the_average_once_it_is_updated(make_policy):
    policy = randomize(make_policy(ema_decay=0.9)).eval()
    obs = observation(policy.config)
    assert policy.acting_model is policy.model  # nothing averaged yet: the weights themselves
    before = _actions(policy, obs)
    policy.update()  # copies the weights into the average
    assert policy.acting_model is policy.ema.module
    torch.testing.assert_close(_actions(policy, obs), before, rtol=0, atol=0)
    randomize(policy, seed=1)  # the live weights move on; the average has not seen them
    torch.testing.assert_close(_actions(policy, obs), before, rtol=0, atol=0)
    policy.update()
    assert not torch.equal(_actions(policy, obs), before)

    plain = randomize(make_policy())  # control: without the average the live weights act at once
    plain_before = _actions(plain, obs)
    randomize(plain, seed=1)
    assert not torch.equal(_actions(plain, obs), plain_before)


def test_the_average_is_saved_resumed_and_restarted_on_another_dataset(tmp_path):
    meta = dataset_meta_like("robot/a", 4, 3, -1.0, 1.0)
    policy = randomize(PadPolicy(tiny_config(ema_decay=0.9), dataset_stats=meta.stats, dataset_meta=meta))
    for seed in range(4):
        randomize(policy, seed=seed)
        policy.update()
    averaged = zip(policy.ema.module.parameters(), policy.model.parameters(), strict=True)
    assert any(not torch.equal(a, b) for a, b in averaged)  # an average, not the last weights
    policy.save_pretrained(tmp_path)
    obs = observation(policy.config)

    evaluated = PadPolicy.from_pretrained(tmp_path)
    assert int(evaluated.ema.n_averaged) == 4
    torch.testing.assert_close(_actions(evaluated, obs), _actions(policy.eval(), obs), rtol=0, atol=0)

    resumed = PadPolicy.from_pretrained(tmp_path, dataset_stats=meta.stats, dataset_meta=meta)
    assert int(resumed.ema.n_averaged) == 4  # same dataset: the average goes on
    for got, want in zip(resumed.ema.parameters(), policy.ema.parameters(), strict=True):
        torch.testing.assert_close(got, want, rtol=0, atol=0)

    new = dataset_meta_like("robot/b", 4, 3, -5.0, 3.0)
    tuned = PadPolicy.from_pretrained(tmp_path, dataset_stats=new.stats, dataset_meta=new)
    assert not tuned.ema.started and tuned.acting_model is tuned.model  # restarts from the loaded weights
    tuned.update()
    for got, want in zip(tuned.ema.module.parameters(), tuned.model.parameters(), strict=True):
        torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_an_averaged_checkpoint_acts_with_its_last_weights_when_asked(tmp_path):
    """`lerobot-eval --policy.path=<ckpt> --policy.ema_decay=0`: the same file, the last step's weights."""
    from lerobot.configs.policies import PreTrainedConfig

    policy = randomize(PadPolicy(tiny_config(ema_decay=0.9)))
    policy.update()
    randomize(policy, seed=1)  # the last weights now differ from their average
    policy.save_pretrained(tmp_path)
    config = PreTrainedConfig.from_pretrained(tmp_path)
    config.ema_decay = 0.0
    last = PadPolicy.from_pretrained(tmp_path, config=config)
    assert last.ema is None
    for got, want in zip(last.model.parameters(), policy.model.parameters(), strict=True):
        torch.testing.assert_close(got, want, rtol=0, atol=0)
    obs = observation(policy.config)
    assert not torch.equal(_actions(last, obs), _actions(policy.eval(), obs))  # the average acts otherwise
