import torch

from coin_warp.motion import layout
from coin_warp.motion.normalize import FeatureNormalizer
from coin_warp.prior.augment import AugmentationConfig, noisy_condition, random_feature_mask, random_visibility

CFG = AugmentationConfig()
N = 40000  # rates to within about +-0.007 (3 sigma at p = 0.5)


def test_mask_probabilities_match_the_appendix():
    trajectory, joints = random_visibility(N, CFG, torch.Generator().manual_seed(0))
    hide_traj, hide_root = ~trajectory, ~joints[:, 0]
    tol = 0.01
    assert abs(hide_traj.float().mean() - 0.5) < tol
    assert abs(hide_root.float().mean() - 0.5) < tol
    assert abs((hide_traj & hide_root).float().mean() - 0.25) < tol  # independent
    body = ~joints[:, 1:]
    lower = torch.tensor([j - 1 for j in layout.LOWER_BODY_JOINTS])
    upper = torch.tensor([j - 1 for j in range(1, 24) if j not in layout.LOWER_BODY_JOINTS])
    # upper joint hidden: whole pose (0.2), else random joints (0.5 x 0.3)
    assert abs(body[:, upper].float().mean() - (1 - 0.8 * 0.85)) < tol
    # lower joint: also the lower half (0.2)
    assert abs(body[:, lower].float().mean() - (1 - 0.8 * 0.8 * 0.85)) < tol
    # every body joint hidden at once: whole pose, or (rarely) all by chance
    assert abs(body.all(1).float().mean() - 0.2) < tol
    # the lower half hidden as a block, upper body all visible: lower-half event without others
    only_lower = body[:, lower].all(1) & ~body[:, upper].any(1)
    assert abs(only_lower.float().mean() - 0.2 * 0.8 * (0.5 + 0.5 * 0.7**15)) < tol
    # random joints: given neither block event, each joint is hidden with p = 0.5 x 0.3
    neither = ~body[:, lower].all(1) & ~body.all(1)
    assert abs(body[neither][:, upper].float().mean() - 0.15) < tol


def test_feature_mask_is_constant_over_each_window_and_follows_the_layout():
    mask = random_feature_mask(64, 10, CFG, torch.Generator().manual_seed(1))
    assert mask.shape == (64, 10, 151)
    assert torch.equal(mask, mask[:, :1].expand_as(mask))
    assert set(mask.unique().tolist()) <= {0.0, 1.0}
    # each joint's 6 dims share one value
    body = mask[:, 0, layout.BODY_POSE].reshape(64, 23, 6)
    assert torch.equal(body, body[..., :1].expand_as(body))


def test_condition_noise_levels_in_feature_units():
    std = torch.rand(151) + 0.5
    normalizer = FeatureNormalizer(torch.zeros(151), std)
    x0 = torch.zeros(2000, 4, 151)
    noisy = normalizer.denormalize(noisy_condition(x0, normalizer, CFG, torch.Generator().manual_seed(2)))
    measured = noisy.reshape(-1, 151).std(0)
    assert torch.allclose(measured[layout.TRANSL], torch.full((3,), 0.1), rtol=0.05)
    assert torch.allclose(measured[layout.ROOT_ORIENT], torch.full((6,), 0.05), rtol=0.05)
    assert torch.allclose(measured[layout.BODY_POSE], torch.full((138,), 0.01), rtol=0.05)
    assert torch.equal(measured[layout.CONTACTS], torch.zeros(4))
