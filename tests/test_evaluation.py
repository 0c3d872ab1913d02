"""Scoring in the real env: batched episodes are the unbatched ones, and evaluations never share initial states."""

import pytest
import torch

from torchrl_mlirl.envs import make_real_env
from torchrl_mlirl.evaluation import EVAL_SEED_STRIDE, evaluate_policy, evaluation_seed
from torchrl_mlirl.modules import make_sac_actor


def test_batched_evaluation_gives_each_copy_the_episode_of_its_seed():
    """Copy i of a batched env seeded s plays the first episode of an unbatched env seeded s + i: the same length
    and return (an untrained hopper actor falls within ~50 steps, too few for float rounding to part them), one
    policy call per step for all copies; 5 episodes from 3 copies take two rounds."""
    torch.manual_seed(0)
    actor = make_sac_actor(11, 3)
    one = [evaluate_policy(make_real_env("hopper", seed=11 + i), actor, 1, keep_rollouts=True) for i in range(3)]
    calls = []
    actor.register_forward_hook(lambda mod, args, out: calls.append(out.batch_size))
    batched = evaluate_policy(make_real_env("hopper", seed=11, num_envs=3), actor, 5, keep_rollouts=True)
    assert batched.lengths[:3] == [r.lengths[0] for r in one]
    assert batched.returns[:3] == pytest.approx([r.returns[0] for r in one], rel=1e-5)
    assert len(set(batched.lengths[:3])) > 1  # copies end at different steps: each is cut at its own done
    assert len(batched.returns) == len(batched.lengths) == 5
    assert all(b == torch.Size([3]) for b in calls)
    assert len(calls) == max(batched.lengths[:3]) + max(batched.lengths[3:] + [0])  # a round ends with its last
    rollouts = batched.extra["rollouts"]
    assert [r.shape[0] for r in rollouts] == batched.lengths
    for i in range(3):
        assert torch.allclose(rollouts[i]["observation"], one[i].extra["rollouts"][0]["observation"], atol=1e-4)
        assert rollouts[i]["next", "done"][-1].all() and not rollouts[i]["next", "done"][:-1].any()


def test_batched_evaluation_stops_at_max_steps():
    res = evaluate_policy(make_real_env("hopper", seed=0, num_envs=2), None, 3, max_steps=5)
    assert res.lengths == [5, 5, 5]  # random actions keep the hopper up for 5 steps
    with pytest.raises(ValueError, match="num_envs"):
        make_real_env("hopper", num_envs=0)


def test_training_evaluations_never_share_an_initial_state():
    """Every (run seed, evaluation step) gets its own 10 env seeds, disjoint from every other's."""
    seeds = [evaluation_seed(seed, step, 10) + i for seed in range(3) for step in range(0, 300_001, 1000)
             for i in range(10)]
    assert len(set(seeds)) == len(seeds)
    assert evaluation_seed(0, 0, 10) >= 7_000_000  # above the datasets' and the demos' seeds
    assert evaluation_seed(1, 0, 10) == evaluation_seed(0, EVAL_SEED_STRIDE, 10)
