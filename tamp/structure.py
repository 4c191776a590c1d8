"""The structure data model: blocks at target poses in a scene (immutable).

:class:`Structure` and :class:`BlockSpec` are what a spec file describes once
it has been loaded and validated (:func:`tamp.spec.load_spec`); skills,
backends and the pipeline read them and never change them.  Frames: the
place frame of the scene for block poses, the world (robot base) frame for
:meth:`Structure.world_pose`.  Units: metres, degrees for ``rotation_deg``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property
from typing import cast

import numpy as np

from tamp.blocks import BlockType
from tamp.errors import did_you_mean
from tamp.geometry import Vec3, pose_matrix
from tamp.scene import Scene

DOWN: Vec3 = (0.0, 0.0, -1.0)
"""The default approach direction: straight down."""


@dataclass(frozen=True)
class BlockSpec:
    """One block of a structure at its target pose.

    ``position`` (m) and ``rotation_deg`` (roll, pitch, yaw, extrinsic x-y-z)
    place the block frame in the place frame.  ``after`` lists blocks that
    must be placed before this one.  ``approach`` is the unit direction the
    block moves along for the last stretch into its pose, in the place frame
    (default straight down).  ``pickup_rotation_deg`` (roll, pitch, yaw, world
    frame) is its orientation in its pickup pocket, ``None``: that of its
    target.  ``index`` is its position in the spec's list;
    ``line`` the spec line it starts on (``None`` when unknown).
    """

    id: str
    type: BlockType
    position: Vec3
    rotation_deg: Vec3 = (0.0, 0.0, 0.0)
    after: tuple[str, ...] = ()
    approach: Vec3 = DOWN
    index: int = 0
    pickup_rotation_deg: Vec3 | None = None
    line: int | None = field(default=None, compare=False)

    @property
    def T_place_block(self) -> np.ndarray:
        """Target pose (4x4) of the block frame in the place frame."""
        return pose_matrix(self.position, self.rotation_deg)


@dataclass(frozen=True)
class Structure:
    """A validated structure: blocks at target poses in a scene.

    Immutable; what changes during a build lives elsewhere.  ``source`` is
    the spec's path (or ``"<string>"``); ``types`` the block types the spec
    defined itself.  Make one with :func:`load_spec` or :func:`parse_spec`,
    which validate it; the constructor does not.
    """

    name: str
    blocks: tuple[BlockSpec, ...]
    scene: Scene = field(default_factory=Scene)
    source: str = "<string>"
    types: tuple[BlockType, ...] = ()

    def __post_init__(self) -> None:
        ids = tuple(b.id for b in self.blocks)
        if self.scene.block_ids != ids:
            # The scene assigns pockets in block order; keep it in step.
            object.__setattr__(self, "scene", dataclasses.replace(self.scene, block_ids=ids))

    @cached_property
    def _by_id(self) -> dict[str, BlockSpec]:
        return {b.id: b for b in self.blocks}

    @property
    def ids(self) -> tuple[str, ...]:
        """Block ids in spec order."""
        return tuple(b.id for b in self.blocks)

    def block(self, block_id: str) -> BlockSpec:
        """The block with this id; ``KeyError`` (with a suggestion) if there is none."""
        try:
            return self._by_id[block_id]
        except KeyError:
            raise KeyError(f"no block {block_id!r} in {self.name}{did_you_mean(block_id, self.ids)}") from None

    def place_pose(self, block_id: str) -> np.ndarray:
        """Target pose (4x4) of a block in the place frame."""
        return self.block(block_id).T_place_block

    def world_pose(self, block_id: str) -> np.ndarray:
        """Target pose (4x4) of a block in the world (robot base) frame."""
        return cast("np.ndarray", self.scene.T_world_place @ self.block(block_id).T_place_block)

    def pocket_pose(self, key: str | int) -> np.ndarray:
        """Pose (4x4, world) where a block (by id or spec index) waits in its pickup pocket.

        The block has its pickup orientation (``pickup_rotation_deg``, by
        default its target orientation), its lowest point
        ``scene.pickup.pocket_depth`` below the pickup table's top.
        """
        block_id = self.blocks[key].id if isinstance(key, int) else key
        b = self.block(block_id)
        R = self.pickup_rotation(block_id)
        return self.scene.pocket_pose(block_id, R, b.type.bbox_vertices())

    def pickup_rotation(self, block_id: str) -> np.ndarray:
        """Orientation (3x3, world) of a block in its pickup pocket."""
        b = self.block(block_id)
        if b.pickup_rotation_deg is None:
            return self.world_pose(block_id)[:3, :3]
        return pose_matrix((0.0, 0.0, 0.0), b.pickup_rotation_deg)[:3, :3]

    def where(self, block_id: str) -> str:
        """``file:line`` of a block, for messages."""
        line = self.block(block_id).line
        return f"{self.source}:{line}" if line else self.source
