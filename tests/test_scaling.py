"""People of other sizes: the default human scaled (its exact distance, its per-link field), the keypoint fit's
estimate of a person's size, and the fit keeping up with a fast hand."""

import numpy as np
import pytest
import torch
from conftest import assert_close
from redsdf.errors import InputError
from redsdf.geometry.articulated import HUMAN_HEIGHT, ArticulatedBody, load_articulated, load_human
from redsdf.model.links import LinkField, from_networks
from redsdf.model.redsdf import ReDSDFConfig, ReDSDFNet
from redsdf.perception.ik import BodyPoints, KeypointFitConfig, KeypointFitter
from redsdf.perception.keypoints import FORMATS, Keypoints, landmarks_for
from redsdf.perception.size import BodySize

COCO = FORMATS["coco17"]
LONG_LEGS = {"left_upperleg": 1.08, "right_upperleg": 1.08, "left_lowerleg": 1.06, "right_lowerleg": 1.06,
             "left_upperarm": 0.94, "right_upperarm": 0.94}


@pytest.fixture(scope="module")
def human():
    return load_articulated("human")


def swinging_arms(body, peak_speed: float = 5.0, seconds: float = 2.0, fps: float = 30.0):
    """q (T, 36), root poses (T, 4, 4) and times (T,) s of the body swinging its right arm (shoulder and elbow)
    so that the right hand's middle peaks at ``peak_speed`` m/s, the left arm against it and the trunk turning:
    motion as fast as a gesture, at a tracker's rate."""
    names = list(body.joint_names)

    def poses(t: np.ndarray, w: float) -> np.ndarray:
        q = np.tile(body.default_q, (len(t), 1))
        q[:, names.index("right_shoulder_Z")] = np.sin(w * t)
        q[:, names.index("right_elbow_Z")] = 0.9 + 0.6 * np.sin(w * t + 0.8)
        q[:, names.index("left_shoulder_Z")] = -0.6 * np.sin(w * t)
        q[:, names.index("middle_lumbar_Z")] = 0.3 * np.sin(0.5 * w * t)
        return np.clip(q, body.limits[:, 0], body.limits[:, 1])

    hand = BodyPoints(body, ["right_hand"], body.placed(["right_hand"], np.array([[0.01, -0.07, 0.0]])))
    fine = np.arange(0.0, 2 * np.pi, 1e-3)  # one period at w = 1 rad/s
    path = hand.at(poses(fine, 1.0), np.repeat(np.eye(4)[None], len(fine), axis=0))[:, 0]
    w = peak_speed / (np.linalg.norm(np.diff(path, axis=0), axis=1).max() / 1e-3)
    t = np.arange(0.0, seconds, 1.0 / fps)
    root = np.repeat(np.eye(4)[None], len(t), axis=0)
    root[:, 2, 3] = 1.056 * body.link_ratio["middle_pelvis"]  # the soles on the floor
    return poses(t, w), root, t


# --- the scaled body and its field -----------------------------------------------------------------------------

def test_the_scaled_human_is_as_tall_as_asked(human):
    assert_close(human.height, HUMAN_HEIGHT, 1e-3, "the default human")
    for height in (1.6, 1.95):
        assert_close(load_human(height).height, height, 1e-9, f"{height} m")
    proportioned = load_human(1.75, LONG_LEGS)
    assert_close(proportioned.height, 1.75, 1e-9, "with longer legs")
    thigh = proportioned.chain.joints["left_knee_Z"].origin[:3, 3]
    shin = proportioned.chain.joints["left_ankle_Z"].origin[:3, 3]
    scale = proportioned.spec.scale
    assert_close(np.linalg.norm(thigh), 0.439 * 1.08 * scale, 1e-6, "the thigh's length")
    assert_close(np.linalg.norm(shin), 0.44 * 1.06 * scale, 1e-6, "the shin's length")
    rebuilt = ArticulatedBody(proportioned.spec)  # from its spec, as a checkpoint's record rebuilds it
    assert rebuilt.fingerprint == proportioned.fingerprint and rebuilt.link_ratio == proportioned.link_ratio
    with pytest.raises(InputError, match="not a rigid group's frame"):
        human.scaled(1.0, {"left_knee": 1.1})
    with pytest.raises(InputError, match="0.5 to 2.5 m"):
        load_human(3.0)


def test_a_scaled_humans_field_is_the_rescaled_meshes_exact_distance(human):
    """The per-link field of the default human's exact groups, scaled, against the exact distance of the rescaled
    meshes, near the body (within 30 cm) and far from it (1 to 3 m), for two scales and for per-segment ratios:
    float32 rounding apart, the same numbers."""
    field = LinkField.from_body(human)
    rng = np.random.default_rng(4)
    q = rng.uniform(0.3 * human.limits[:, 0], 0.3 * human.limits[:, 1])
    for scale, segments in ((0.9, None), (1.1, None), (1.0, LONG_LEGS)):
        person = human.scaled(scale, segments)
        surface = np.concatenate([p.vertices for p in person.posed(q).parts])
        near = surface[rng.choice(len(surface), 300)] + rng.normal(0.0, 0.1, (300, 3))
        direction = rng.normal(size=(100, 3))
        far = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(1.0, 3.0, (100, 1))
        d, g = field.scaled(scale, segments).distance(np.concatenate([near, far]).astype(np.float32),
                                                       q.astype(np.float32))
        d_true, g_true = person.exact(np.concatenate([near, far]), q)
        assert_close(d[:300], d_true[:300], 2e-6, f"near, scale {scale}, segments {segments}")
        assert_close(d[300:], d_true[300:], 2e-5, f"1 to 3 m away, scale {scale}")
        assert_close(g[:300], g_true[:300], 1e-3, f"gradients near, scale {scale}")  # float32 near edges


def test_a_scaled_learned_field_is_the_field_at_the_shrunk_point(human):
    """For uniform scaling the stacked networks' answer is exact: d_s(x, q) = s d(x / s, q), the gradient the
    same (random networks on the human's groups, the blend included)."""
    torch.manual_seed(0)
    groups = human.rigid_groups()
    nets = []
    for group in groups:
        net = ReDSDFNet(ReDSDFConfig(hidden=16, layers=3), dof=0)
        net.set_frame(group.body.centre, group.body.radius)
        nets.append(net)
    field = from_networks(human.chain, nets, [g.frame for g in groups], human.base, human.centre, human.radius,
                          human.name, metadata={"body": human.describe()})
    x = np.random.default_rng(1).normal(0.0, 0.8, (400, 3)).astype(np.float32)
    q = human.default_q.astype(np.float32)
    for scale in (0.85, 1.12):
        scaled = field.scaled(scale)
        d, g = scaled.distance(x, q)
        d_unit, g_unit = field.distance(x / scale, q)
        assert_close(d, scale * d_unit, 1e-5, f"distance, scale {scale}")
        assert_close(g, g_unit, 1e-4, f"gradient, scale {scale}")
        assert scaled.metadata["body"]["spec"]["scale"] == pytest.approx(scale)
        with pytest.raises(ValueError, match="a view"):
            scaled.save("unused")


def test_any_field_is_posed_for_a_scaled_person(human):
    """``for_body``: a field that is not per-link (here the exact distance as a Field) answers for a uniformly
    scaled person as s d(x / s, q), which is that person's exact distance; per-segment ratios it refuses."""
    from redsdf.model.field import ExactField
    from redsdf.model.scaled import ScaledField, for_body

    person = load_human(1.62)
    field = for_body(ExactField(human), person)
    assert isinstance(field, ScaledField) and for_body(field, human) is field
    x = np.random.default_rng(2).normal(0.0, 0.5, (200, 3))
    q = human.default_q
    assert_close(field.distance(x.astype(np.float32), q)[0], person.exact(x, q)[0], 2e-6, "scaled exact field")
    with pytest.raises(InputError, match="per-segment"):
        for_body(ExactField(human), human.scaled(1.0, {"left_upperleg": 1.1}))


def test_a_clip_is_played_with_the_soles_on_the_floor(human):
    """The default human's clips stand its soles on the floor (z = 0); a shorter or taller person plays them
    with the root's height scaled so that theirs stay there too."""
    from redsdf.envs.person import played_by
    from redsdf.motion.clip import Clip
    from redsdf.motion.pick_place import PELVIS_HEIGHT

    root = np.eye(4)
    root[2, 3] = PELVIS_HEIGHT
    clip = Clip(30.0, human.joint_names, human.default_q[None], root[None])
    assert played_by(clip, human) is clip
    for person in (load_human(1.6), load_human(1.95, LONG_LEGS)):
        played = played_by(clip, person)
        soles = min(p.vertices[:, 2].min() for p in person.posed(person.default_q).parts) + played.root[0, 2, 3]
        assert abs(soles) < 1e-3, f"{person.height:.2f} m: soles at {1e3 * soles:.1f} mm"


def test_clips_made_for_a_height_keep_it_and_stand_on_the_floor(human, tmp_path):
    """A clip generated for a 1.6 m person records its height and stands that person's soles on the floor; the
    default human and a 1.95 m person play it with theirs on the floor too; a folder keeps one height."""
    from redsdf.envs.person import played_by
    from redsdf.motion.clip import read_clip
    from redsdf.motion.pick_place import PickPlaceConfig, write_clips

    small, tall = load_human(1.6), load_human(1.95)
    config = PickPlaceConfig(duration_s=0.5)
    clip = read_clip(write_clips(tmp_path, [0], config, progress=False, height=1.6)[0])
    assert clip.height_m == pytest.approx(1.6, abs=1e-6) and played_by(clip, small) is clip
    for person in (small, tall, human):
        played = played_by(clip, person)
        soles = min(p.vertices[:, 2].min() for p in person.posed(person.default_q).parts) + played.root[0, 2, 3]
        assert abs(soles) < 1e-3, f"{person.height:.2f} m: soles at {1e3 * soles:.1f} mm"
    with pytest.raises(InputError, match="made for a person"):
        write_clips(tmp_path, [0, 1], config, progress=False)  # the default human's, into the 1.6 m folder


# --- the fitter ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("height", [1.6, 1.95])
def test_the_fitter_recovers_a_persons_size_from_their_keypoints(human, height):
    """The 1.79 m default human fitted to the exact COCO-17 keypoints of a person of another height: its size
    estimate (one factor, from the first 10 frames) is within 3 % of the truth, and the fit then keeps the
    keypoints within 1 cm on average (with its size fixed: 2.6 to 4.0 cm at 1.6 and 1.95 m, docs/body-size.md)."""
    person = load_human(height)
    q, root, t = swinging_arms(person, peak_speed=2.0, seconds=1.0)
    truth = BodyPoints.landmarks(person, landmarks_for(COCO, "coco17")).at(q, root)
    fitter = KeypointFitter(human, COCO, "coco17", KeypointFitConfig(frame_budget_s=None))
    track = fitter.track(Keypoints(COCO, truth, np.ones(truth.shape[:2]), t))
    scale, _ = fitter.size
    assert abs(scale / person.spec.scale - 1) < 0.03, f"{height} m: scale {scale:.4f}, truth {person.spec.scale:.4f}"
    error = np.linalg.norm(fitter.landmark_positions(track.q, track.root) - truth, axis=2)
    assert error.mean() < 0.01, f"{height} m: mean keypoint error {1e3 * error.mean():.1f} mm"


def test_per_segment_sizes_find_longer_legs(human):
    """A person with 8 % longer thighs and 6 % shorter upper arms than the default human's proportions: the
    per-segment estimate finds both, each within 2 % of the truth."""
    person = load_human(1.75, LONG_LEGS)
    q, root, t = swinging_arms(person, peak_speed=2.0, seconds=1.0)
    truth = BodyPoints.landmarks(person, landmarks_for(COCO, "coco17")).at(q, root)
    fitter = KeypointFitter(human, COCO, "coco17", KeypointFitConfig(size="segments", frame_budget_s=None))
    fitter.track(Keypoints(COCO, truth, np.ones(truth.shape[:2]), t))
    scale, segments = fitter.size
    for link in ("left_upperleg", "right_upperarm"):
        found, true = scale * segments[link], person.link_ratio[link]
        assert abs(found / true - 1) < 0.02, f"{link}: ratio {found:.4f}, truth {true:.4f}"
    with pytest.raises(InputError, match="share out"):
        BodySize(human, (("legs", ("left_upperleg", "right_upperleg")),))


def test_the_fit_keeps_up_with_a_hand_at_5_m_per_s(human):
    """The default human's own COCO-17 keypoints, the right hand swinging at up to 5 m/s at 30 Hz: with the
    convergence rule every tracked keypoint stays within 2 cm of the truth (measured: 3.0 mm mean, 9.1 mm p95,
    17.4 mm at most). The fitter as first shipped (``KeypointFitConfig.original()``: one iteration a frame,
    quadratic smoothing towards the last frame) lags it: 12.5 mm mean, 39.4 mm p95, 200.6 mm at most. The frame
    budget is raised so that the outcome does not hang on how busy the machine is (docs/body-size.md times it)."""
    q, root, t = swinging_arms(human, peak_speed=5.0)
    fitter = KeypointFitter(human, COCO, "coco17", KeypointFitConfig(frame_budget_s=None))
    truth = fitter.landmark_positions(q, root)
    keypoints = Keypoints(COCO, truth, np.ones(truth.shape[:2]), t)
    track = fitter.track(keypoints)
    error = np.linalg.norm(fitter.landmark_positions(track.q, track.root) - truth, axis=2)
    worst = np.unravel_index(np.argmax(error), error.shape)
    assert error.max() < 0.02, f"{1e3 * error.max():.1f} mm at frame {worst[0]}, keypoint {COCO[worst[1]]}"
    original = KeypointFitter(human, COCO, "coco17", KeypointFitConfig.original())
    lagging = original.track(keypoints)
    assert np.linalg.norm(original.landmark_positions(lagging.q, lagging.root) - truth, axis=2).max() > 0.05


def test_the_shared_workspace_makes_its_clips_for_the_persons_height(tmp_path):
    from redsdf.envs.hri import SharedWorkspaceConfig
    from redsdf.experiments.hri import HriExperimentConfig, prepare_clips
    from redsdf.motion.clip import read_clips

    config = HriExperimentConfig(episodes=1, task=SharedWorkspaceConfig(episode_s=0.5, human_height=1.6))
    clips = prepare_clips(config, tmp_path, workers=1, progress=False)
    assert clips["generated"].endswith("clips-1.600m")
    [(_, clip)] = read_clips(clips["generated"])
    assert clip.height_m == pytest.approx(1.6, abs=1e-6)


def test_a_handover_motion_made_for_a_smaller_person_offers_its_hand_scaled():
    """The same seed's handover for the default human and for a 1.6 m person: the smaller one stands on its own
    soles and offers its hand at the default's offset from the pelvis scaled with it (each within the reach's
    1 cm tolerance), and its clip records its height."""
    from redsdf.motion.handover import HandoverMotion, HandoverMotionConfig
    from redsdf.motion.pick_place import PickPlaceConfig, PickPlaceGenerator, root_height

    config = HandoverMotionConfig(duration_s=3.0)
    offered = {}
    for height in (None, 1.6):
        generator = PickPlaceGenerator(PickPlaceConfig(fps=config.fps), load_human(height))
        clip = HandoverMotion(config, generator).clip(3)
        root = clip.root[-1].astype(np.float64)
        assert root[2, 3] == pytest.approx(root_height(generator.body), abs=1e-6)
        assert clip.height_m == (None if height is None else pytest.approx(height, abs=1e-6))
        hand = generator._hand(clip.q[-1].astype(np.float64), "right", root)
        offered[height] = (np.linalg.inv(root) @ np.append(hand, 1.0))[:3]
    scale = load_human(1.6).size[0]
    assert_close(offered[1.6], scale * offered[None], 0.02, "the offered hand, from the pelvis")
