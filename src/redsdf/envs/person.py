"""A person in the simulation who replays a clip and pays the robot no attention (paper IV-C): posed frame by frame,
with the velocity of any point of its body from the clip's neighbouring frames, so that a contact can say who
moved into whom."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from redsdf.envs.bullet import BulletRobot, Contact, PosedBody
from redsdf.geometry.articulated import ArticulatedBody
from redsdf.motion.clip import Clip, resampled


def played_by(clip: Clip, human: ArticulatedBody) -> Clip:
    """A clip as ``human`` plays it: the same joint angles, the root's height above the floor scaled from the
    person the clip was made for (``Clip.height_m``; None: the default human) to ``human``, so that its soles stay
    on the floor. The clip itself where it was made for this body."""
    from redsdf.motion.pick_place import made_for, root_height, same_height

    if same_height(clip.height_m, made_for(human)):
        return clip
    root = clip.root.copy()
    root[:, 2, 3] *= root_height(human) / _root_height_of(clip.height_m)
    return Clip(clip.fps, clip.joint_names, clip.q, root, body=clip.body, height_m=made_for(human))


@lru_cache(maxsize=8)
def _root_height_of(height: float | None) -> float:
    """Metres above the floor at which the root of the default human scaled to ``height`` stands."""
    from redsdf.geometry.articulated import load_human
    from redsdf.motion.pick_place import root_height

    return root_height(load_human(height))


class ReplayedPerson:
    """``body`` in ``sim`` (one static pybullet body per link, ``PosedBody``) at a clip's frames.

    Args:
        sim: the robot's simulation.
        body: the person (the default human, or it at another size).
        loop: past the clip's end start it over (the shared workspace), else hold its last frame (the handover).
        fps: play every clip resampled to this rate (``motion.clip.resampled``, frames per second); None: at its
            own rate, each frame held until the next.
    """

    def __init__(self, sim: BulletRobot, body: ArticulatedBody, loop: bool = True, fps: float | None = None):
        self.body, self.loop, self.fps = body, loop, fps
        self.posed: PosedBody = sim.add_posed_body(body)
        self.clip: Clip | None = None
        self.frame = 0

    @property
    def names(self) -> dict[int, str]:
        """pybullet body id -> link name, for ``BulletRobot.contacts_with``."""
        return self.posed.names

    @property
    def stamp_s(self) -> float:
        """The clip time of the frame shown, seconds: a replayed frame held for two control steps keeps it."""
        return self.frame / self.clip.fps

    def reset(self, clip: Clip) -> None:
        clip = played_by(clip.for_body(self.body.joint_names), self.body)
        self.clip = clip if self.fps is None else resampled(clip, self.fps)
        # every frame's link poses in one batch: the person is then only placed, step by step
        self._links = self.clip.root.astype(np.float64)[:, None] @ self.body.link_poses(self.clip.q)

    def pose(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Put the person at the clip's frame for ``time_s`` seconds; its q (dof,) and base pose (4, 4)."""
        self.frame = self.clip.frame_at(time_s, loop=self.loop)
        self.posed.place(self._links[self.frame])
        return self.clip.q[self.frame].astype(np.float64), self.clip.root[self.frame].astype(np.float64)

    def point_velocity(self, link: str, point: np.ndarray) -> np.ndarray:
        """(3,) m/s, world: the velocity of the body point of ``link`` now at ``point`` (3,) world, by the central
        difference of the link's poses over the neighbouring frames (one-sided at the clip's ends)."""
        k = self.body.link_names.index(link)
        before, after = max(self.frame - 1, 0), min(self.frame + 1, self.clip.frames - 1)
        if after == before:
            return np.zeros(3)
        now = self._links[self.frame, k]
        local = np.linalg.solve(now, np.append(np.asarray(point, dtype=np.float64), 1.0))
        moved = (self._links[after, k] @ local - self._links[before, k] @ local)[:3]
        return moved * self.clip.fps / (after - before)

    def with_speeds(self, contacts: list[Contact]) -> list[Contact]:
        """The robot's contacts with this person, each with the person's speed towards the robot along the
        contact normal (``Contact.other_speed``)."""
        return [contact if contact.other_point is None else replace(contact, other_speed=float(
            self.point_velocity(contact.link_b, contact.other_point) @ np.asarray(contact.normal)))
                for contact in contacts]
