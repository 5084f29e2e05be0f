"""L_HSR's mirror: scene points seen on the body lie in front of it, a bound on s from above."""

import numpy as np
import torch

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit.scene_front import FrontPairs, front_loss, seen_on_body


def _sequence():
    from coin_warp.body import load_body_model

    body = load_body_model()
    obs, truth = synthesize(SequenceSpec(seed=202, camera="handheld", num_frames=40, num_points=3000), body=body)
    T = obs.num_frames
    with torch.no_grad():
        joints = body.joints(
            torch.as_tensor(obs.smpl_betas, dtype=torch.float32),
            torch.as_tensor(obs.smpl_global_orient, dtype=torch.float32),
            torch.as_tensor(obs.smpl_body_pose, dtype=torch.float32).reshape(T, 69),
            torch.as_tensor(obs.smpl_transl, dtype=torch.float32),
        )
    return obs, truth, joints


def test_seen_points_on_the_body_push_a_too_large_scale_down_and_leave_a_small_one_alone():
    obs, truth, joints = _sequence()
    pairs = seen_on_body(obs, joints.double().numpy())
    assert len(pairs) >= 10
    # every pair is a seen point of its frame
    seen = obs.visibility_dense()
    assert seen[pairs.frames.numpy(), pairs.points.numpy()].all()

    def value_and_slope(factor):
        log_s = torch.tensor(float(np.log(truth.slam_scale * factor)), requires_grad=True)
        R = torch.as_tensor(obs.slam_cam_to_world[:, :3, :3], dtype=torch.float32)
        c = torch.as_tensor(obs.slam_cam_to_world[:, :3, 3], dtype=torch.float32)
        points = torch.as_tensor(obs.scene_points, dtype=torch.float32)
        K = torch.as_tensor(obs.intrinsics, dtype=torch.float32)
        loss = front_loss(pairs, points, R, c, log_s.exp(), joints, K, len(points))
        (slope,) = torch.autograd.grad(loss, log_s)
        return float(loss), float(slope)

    small, large = value_and_slope(0.3), value_and_slope(3.0)
    assert small[0] < 0.1 * large[0] and large[1] > 0  # only a too-large s is penalised, and it is pushed down


def test_no_pairs_means_no_loss():
    empty = FrontPairs(torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64))
    s = torch.tensor(2.0, requires_grad=True)
    loss = front_loss(empty, torch.zeros(1, 3), torch.eye(3)[None], torch.zeros(1, 3), s, torch.ones(1, 24, 3),
                      torch.eye(3), 1)  # fmt: skip
    assert float(loss) == 0.0 and loss.requires_grad
