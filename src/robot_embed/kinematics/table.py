"""Robots as tensors: every robot of a list flattened once, and the two layouts read from it.

:class:`RobotTable` concatenates the per-node arrays of every robot of a dataset (or of
any list of robots): the one flattening of :class:`~robot_embed.robots.tree.KinematicTree`
(Pinocchio's model, for many robots). Everything that computes reads it in one of two
layouts:

- :meth:`RobotTable.group` → :class:`TreeGroup`: robots of one topology as dense (R, N)
  tensors, the unit that exact FK, IK, collision checks and dataset generation batch over;
- :meth:`RobotTable.gather` → :class:`FlatTrees`: a batch of B trees of mixed shapes as N
  nodes with global parent indices and a level layout, built with a handful of vectorised
  ops (no Python loop over samples or nodes), for the models and their metrics. The spatial
  joint data (fixed transforms, axes, limits, mimic, FK constants) are gathered on first
  use, so a batch that never reads them (the planar models' training step) does not pay
  for them.

FK of either is one batched composition per depth level (:mod:`robot_embed.kinematics.fk`),
or the planar kernels where every robot of the batch is planar (``planar``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache

import numpy as np
import torch
from torch import Tensor

from robot_embed.errors import InputError
from robot_embed.kinematics.fk import (
    Frames,
    JointConstants,
    batch_first,
    compose,
    joints_to_nodes,
    planar_frames,
    planar_to_frames,
    quaternion_to_matrix,
)
from robot_embed.kinematics.levels import LevelLayout, level_layout
from robot_embed.robots.tree import (
    CONTINUOUS,
    LOOP_ROWS,
    PRISMATIC,
    REVOLUTE,
    KinematicTree,
    coupling_terms,
    printable,
)

#: Loop kinds by code (:attr:`FlatLoops.kind`).
LOOP_KINDS = tuple(LOOP_ROWS)


class _FromTable:
    """A per-node array of the :class:`RobotTable`, gathered for a :class:`FlatTrees` on
    first read and kept on it (a non-data descriptor: the instance's value wins after)."""

    def __init__(self, column: str) -> None:
        self.column = column

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, flat: FlatTrees | None, owner: type) -> Tensor:
        if flat is None:
            raise AttributeError(f"{self.name} is a per-batch array of FlatTrees instances")
        value = getattr(flat.table, self.column)[flat.source.cpu()].to(flat.root.device)
        flat.__dict__[self.name] = value
        return value


@dataclass
class FlatLoops:
    """The loop closures of a flat batch (:class:`~robot_embed.robots.tree.Loop`'s fields).

    Shapes (E loops): nodes (E, 2) global nodes, -1 for the base frame; kind (E,) codes into
    :data:`LOOP_KINDS`; xyz (E, 2, 3) and rotation (E, 2, 3, 3) each anchor frame in its
    node's frame; polynomial (E, 5) a joint coupling's; terms (E, T) the global nodes of
    its linear terms (-1: none) and weights (E, T) theirs.
    """

    nodes: Tensor
    kind: Tensor
    xyz: Tensor
    rotation: Tensor
    polynomial: Tensor
    terms: Tensor
    weights: Tensor


@dataclass
class FlatTrees:
    """B trees flattened to N nodes, batch-first.

    Shapes:
        graph: (N,) tree of each node; local: (N,) pre-order index inside its tree;
        parent: (N,) global index, -1 at roots; depth: (N,); root: (B,) global root index;
        structure: (B,) robot index of each tree; layout: levels of all trees together
            (trees by descending height, then parent row, then sibling order);
        joint_column: (N,) column of each node's joint position, -1 where it has none;
        mimic_source: (N,) global node a mimic joint follows, -1 elsewhere;
        constants: :class:`JointConstants` of every node (the node axis last);
        joint_type: (N,) codes into ``JOINT_TYPES``; origin_xyz, axis: (N, 3);
        origin_rotation: (N, 3, 3); wraps: (N,) bool, continuous joints;
        lower, upper, mimic_multiplier, mimic_offset,
        link_length, frame_yaw, link_direction: (N,); is_end_effector: (N,) bool;
        ee: (E,) global index of every EE, trees in order and EEs in pre-order; ee_graph: (E,);
        source: (N,) the table row of each node. ``constants``, ``origin_*``, ``axis``,
        ``wraps``, the limits and the mimic data are read from ``table`` on first use.
    """

    graph: Tensor
    local: Tensor
    parent: Tensor
    depth: Tensor
    root: Tensor
    structure: Tensor
    layout: LevelLayout
    joint_column: Tensor
    mimic_source: Tensor
    joint_type: Tensor
    link_length: Tensor
    frame_yaw: Tensor
    link_direction: Tensor
    is_end_effector: Tensor
    ee: Tensor
    ee_graph: Tensor
    planar: bool
    #: (N,) bool: a closed chain's passive joints (the loops set them, not the inputs).
    passive: Tensor
    #: (E, 2) global nodes joined by a closed chain's loops (a base anchor: the root).
    loop_edges: Tensor
    #: (E,) each loop's row of the table's loop data (:attr:`loops`).
    loop_rows: Tensor
    #: (N,) the table row of every node, and the table, for the joint data gathered lazily.
    source: Tensor
    table: RobotTable

    @cached_property
    def loops(self) -> FlatLoops:
        """The loops' anchors, kinds and couplings (the rows of :attr:`loop_edges`)."""
        t, rows, device = self.table, self.loop_rows.cpu(), self.root.device
        on_base = t.loop_on_base[rows].to(device)
        start = self.loop_edges[:, :1] - t.loop_local[rows, :1].to(device)  # each tree's first
        terms = t.loop_terms[rows].to(device)
        return FlatLoops(
            torch.where(on_base, -1, self.loop_edges),
            t.loop_kind[rows].to(device),
            t.loop_xyz[rows].to(device),
            t.loop_rotation[rows].to(device),
            t.loop_polynomial[rows].to(device),
            torch.where(terms >= 0, terms + start, -1),
            t.loop_weights[rows].to(device),
        )

    @cached_property
    def constants(self) -> JointConstants:
        return self.table.constants.take(self.source.cpu()).to(self.root.device)

    @property
    def wraps(self) -> Tensor:
        """(N,) bool: continuous joints."""
        return self.joint_type == CONTINUOUS

    origin_xyz = _FromTable("origin_xyz")
    origin_rotation = _FromTable("origin_rotation")
    axis = _FromTable("axis")
    lower = _FromTable("joint_lower")
    upper = _FromTable("joint_upper")
    mimic_multiplier = _FromTable("mimic_multiplier")
    mimic_offset = _FromTable("mimic_offset")

    @property
    def num_graphs(self) -> int:
        return int(self.root.shape[0])

    @property
    def ee_rank(self) -> Tensor:
        """(E,) the rank of each EE among its tree's EEs (0 for the first)."""
        counts = torch.bincount(self.ee_graph, minlength=self.num_graphs)
        first = torch.cumsum(counts, 0) - counts
        return torch.arange(self.ee.numel(), device=self.ee.device) - first[self.ee_graph]

    @property
    def slides(self) -> Tensor:
        """(N,) bool: prismatic joints."""
        return self.joint_type == PRISMATIC

    @property
    def rotates(self) -> Tensor:
        """(N,) bool: revolute and continuous joints."""
        return (self.joint_type == REVOLUTE) | (self.joint_type == CONTINUOUS)

    @property
    def num_nodes(self) -> int:
        return int(self.parent.shape[0])

    def to(self, device: torch.device | str) -> FlatTrees:
        moved = {
            f.name: getattr(self, f.name).to(device)
            for f in fields(self)
            if isinstance(getattr(self, f.name), Tensor | LevelLayout | JointConstants)
        }
        return replace(self, **moved)

    @cached_property
    def joint_nodes(self) -> Tensor:
        """(J_total,) the nodes with a joint position, trees in order."""
        return torch.nonzero(self.joint_column >= 0).squeeze(-1)

    @cached_property
    def mimic_nodes(self) -> Tensor:
        """(M,) the nodes of mimic joints."""
        return torch.nonzero(self.mimic_source >= 0).squeeze(-1)

    def node_positions(self, joint_positions: Tensor) -> Tensor:
        """Joint positions (B, J) zero-padded → per-node positions (N,): 0 at nodes without
        a joint, mimic joints following their source."""
        joints, nodes = self.joint_nodes, self.mimic_nodes
        q = joint_positions[self.graph[joints], self.joint_column[joints]]
        mimic = None
        if nodes.numel():
            mimic = (
                nodes,
                self.mimic_source[nodes],
                self.mimic_multiplier[nodes].to(q.dtype),
                self.mimic_offset[nodes].to(q.dtype),
            )
        return joints_to_nodes(q, joints, self.num_nodes, mimic, dim=0)

    def joint_positions(self, node_positions: Tensor, width: int) -> Tensor:
        """Per-node positions (N, ...) → joint positions (B, width, ...), zero-padded."""
        out = node_positions.new_zeros((self.num_graphs, width, *node_positions.shape[1:]))
        joints = self.joint_nodes
        out[self.graph[joints], self.joint_column[joints]] = node_positions[joints]
        return out


def flat_forward_kinematics(flat: FlatTrees, node_positions: Tensor) -> Frames:
    """Frames (N, ...) of every node of a flat batch, differentiable in ``node_positions``
    (N,). All-planar batches take the planar fast path."""
    dtype = node_positions.dtype
    if flat.planar:
        heading, x, y = planar_frames(
            node_positions,
            flat.link_length.to(dtype),
            flat.frame_yaw.to(dtype),
            flat.link_direction.to(dtype),
            flat.parent,
            flat.layout,
            chain=False,
        )
        return planar_to_frames(heading, x, y)
    rotation, position = flat.constants.to(dtype=dtype).local(node_positions)
    return batch_first(*compose(rotation, position, flat.layout))


def _cat(trees: Sequence[KinematicTree], key: str) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(np.concatenate([getattr(t, key) for t in trees])))


class RobotTable:
    """Every robot of a list flattened once into node tensors (see the module docstring).

    ``max_nodes`` and ``max_joints`` are the largest robot's; ``gather`` pads joint
    positions to any width of at least the batch's largest robot.
    """

    def __init__(self, trees: Sequence[KinematicTree], passive: Tensor | None = None) -> None:
        if not trees:
            raise InputError("expected at least one robot")
        self.trees = list(trees)
        #: (N,) bool over every node: a closed chain's nodes that are not its inputs, for
        #: the models (:func:`~robot_embed.kinematics.loops.passive_nodes`; the batching
        #: layer passes them); none where not given (the exact kinematics need none).
        nodes = sum(t.n_nodes for t in self.trees)
        self.passive = torch.zeros(nodes, dtype=torch.bool) if passive is None else passive
        sizes = np.asarray([t.n_nodes for t in trees], dtype=np.int64)
        self.max_nodes = int(sizes.max())
        self.n_nodes = torch.from_numpy(sizes)
        self.offset = torch.from_numpy(np.concatenate([[0], np.cumsum(sizes)[:-1]]))
        self.parent = _cat(trees, "parents")
        self.depth = _cat(trees, "depth")
        self.height = torch.as_tensor([t.height for t in trees])
        self.n_joints = torch.as_tensor([t.n_joints for t in trees])
        self.max_joints = int(self.n_joints.max())
        self.planar = torch.as_tensor([t.is_planar for t in trees])
        columns = []
        for t in trees:
            column = np.full(t.n_nodes, -1, dtype=np.int64)
            column[t.joint_nodes] = np.arange(t.n_joints)
            columns.append(column)
        self.joint_column = torch.from_numpy(np.concatenate(columns))
        self.joint_type = types = _cat(trees, "joint_types")
        # each robot's loop edges (local nodes, a base anchor as the root), and their count
        edges = [[(max(lp.nodes[0], 0), max(lp.nodes[1], 0)) for lp in t.loops] for t in trees]
        self.loop_count = torch.as_tensor([len(e) for e in edges])
        self.loop_local = torch.as_tensor(
            [pair for e in edges for pair in e], dtype=torch.long
        ).reshape(-1, 2)
        self.loop_offset = torch.cumsum(self.loop_count, 0) - self.loop_count
        loops = [lp for t in trees for lp in t.loops]
        self.loop_on_base = torch.as_tensor(
            [[n < 0 for n in lp.nodes] for lp in loops], dtype=torch.bool
        ).reshape(-1, 2)
        self.loop_kind = torch.as_tensor(
            [LOOP_KINDS.index(lp.kind) for lp in loops], dtype=torch.long
        )
        self.loop_xyz, self.loop_rotation, self.loop_polynomial = (
            torch.from_numpy(np.stack([getattr(lp, key) for lp in loops]))
            if loops
            else torch.zeros((0, *shape), dtype=torch.float64)
            for key, shape in (("xyz", (2, 3)), ("rotation", (2, 3, 3)), ("polynomial", (5,)))
        )
        self.loop_terms, self.loop_weights = map(torch.from_numpy, coupling_terms(loops))
        self.constants = JointConstants.from_arrays(
            _cat(trees, "origin_rotation"),
            _cat(trees, "origin_xyz"),
            _cat(trees, "axis"),
            ((types == REVOLUTE) | (types == CONTINUOUS)).double(),
            (types == PRISMATIC).double(),
        )
        for key in (
            "is_end_effector",
            "mimic_source",
            "origin_xyz",
            "origin_rotation",
            "axis",
            "joint_lower",
            "joint_upper",
            "mimic_multiplier",
            "mimic_offset",
            "link_lengths",
            "frame_yaw",
            "link_direction",
        ):
            setattr(self, key, _cat(trees, key))

    def __len__(self) -> int:
        return int(self.n_nodes.shape[0])

    def gather(self, structure: Tensor) -> FlatTrees:
        """The trees of robots ``structure`` (B,) as one flat batch."""
        structure = structure.long()
        sizes = self.n_nodes[structure]
        total = int(sizes.sum())
        starts = torch.cumsum(sizes, 0) - sizes  # (B,) first node of each tree in the batch
        graph = torch.repeat_interleave(torch.arange(structure.shape[0]), sizes, output_size=total)
        local = torch.arange(total) - starts[graph]
        source = self.offset[structure][graph] + local  # rows of the table
        local_parent = self.parent[source]
        parent = torch.where(local_parent >= 0, local_parent + starts[graph], local_parent)
        local_mimic = self.mimic_source[source]
        mimic = torch.where(local_mimic >= 0, local_mimic + starts[graph], local_mimic)
        depth = self.depth[source]
        height = self.height[structure]
        rank = torch.empty_like(height)
        rank[torch.argsort(height, descending=True, stable=True)] = torch.arange(height.shape[0])
        width = self.max_nodes
        layout = level_layout(parent, depth, rank[graph] * width + local)
        is_ee = self.is_end_effector[source]
        ee = torch.nonzero(is_ee).squeeze(-1)
        counts = self.loop_count[structure]
        loop_tree = torch.repeat_interleave(torch.arange(structure.shape[0]), counts)
        loop_rows = self.loop_offset[structure][loop_tree] + (
            torch.arange(int(counts.sum())) - (torch.cumsum(counts, 0) - counts)[loop_tree]
        )
        loop_edges = self.loop_local[loop_rows] + starts[loop_tree][:, None]
        return FlatTrees(
            graph=graph,
            local=local,
            parent=parent,
            depth=depth,
            root=starts,
            structure=structure,
            layout=layout,
            joint_column=self.joint_column[source],
            mimic_source=mimic,
            joint_type=self.joint_type[source],
            link_length=self.link_lengths[source],
            frame_yaw=self.frame_yaw[source],
            link_direction=self.link_direction[source],
            is_end_effector=is_ee,
            ee=ee,
            ee_graph=graph[ee],
            planar=bool(self.planar[structure].all()),
            passive=self.passive[source],
            loop_edges=loop_edges,
            loop_rows=loop_rows,
            source=source,
            table=self,
        )

    def group(self, rows: Sequence[int], dtype: torch.dtype = torch.float64) -> TreeGroup:
        """Robots ``rows`` of one :func:`group_key` as a dense :class:`TreeGroup`, read
        from this table's columns."""
        trees = [self.trees[i] for i in rows]
        if not trees:
            raise InputError("expected at least one robot")
        first = trees[0]
        if any(group_key(t) != group_key(first) for t in trees):
            raise InputError("expected robots of one topology in a TreeGroup; group them first")
        index = self.offset[list(rows)][:, None] + torch.arange(first.n_nodes)  # (R, N)
        n_nodes, n_robots = first.n_nodes, len(trees)
        constants = self.constants.take(index.T.reshape(-1)).to(dtype=dtype)
        constants = constants.unflatten(n_nodes, n_robots)

        def take(column: Tensor) -> Tensor:
            return column[index].to(dtype)

        return TreeGroup(
            trees=trees,
            parents=torch.tensor(first.parents),
            layout=tree_layout(first),
            chain=first.is_chain,
            planar=bool(self.planar[list(rows)].all()),
            constants=constants,
            rotates=constants.rotates.T,
            slides=constants.slides.T,
            wraps=self.joint_type[index] == CONTINUOUS,
            lower=take(self.joint_lower),
            upper=take(self.joint_upper),
            mimic_source=torch.tensor(first.mimic_source),
            mimic_multiplier=take(self.mimic_multiplier),
            mimic_offset=take(self.mimic_offset),
            joint_nodes=torch.tensor(first.joint_nodes),
            end_effectors=torch.tensor(first.end_effectors),
            ancestors=torch.tensor(first.ancestor_matrix),
            link_lengths=take(self.link_lengths),
            frame_yaw=take(self.frame_yaw),
            link_direction=take(self.link_direction),
        )


# ---------------------------------------------------------------------- dense groups
def tree_layout(tree: KinematicTree) -> LevelLayout:
    """The level layout of one tree's nodes (levels in pre-order)."""
    return level_layout(
        torch.tensor(tree.parents), torch.tensor(tree.depth), torch.arange(tree.n_nodes)
    )


def group_key(tree: KinematicTree) -> tuple:
    """Trees with equal keys batch densely in one :class:`TreeGroup`: the same parents, the
    same DOF nodes, the same mimic sources and the same primary EE (joint types and
    geometry may differ), and a closed chain's loops between the same nodes with the same
    actuated joints (the anchors may differ)."""
    loops = tuple((lp.kind, lp.nodes, lp.terms) for lp in tree.loops)
    actuated = () if tree.actuated is None else tuple(tree.actuated.tolist())
    return (
        tree.topology_key,
        tuple(tree.joint_nodes.tolist()),
        tuple(tree.mimic_source.tolist()),
        loops,
        actuated,
        tree.primary_end_effector,
    )


@dataclass
class TreeGroup:
    """Trees of one :func:`group_key` as dense tensors: the unit that IK and FK batch over.

    Shapes (R robots, N nodes, J joints, K end effectors):
        constants: :class:`JointConstants` with the robot axis last (fixed transforms, axes);
        rotates, slides, wraps: (R, N) masks of revolute+continuous, prismatic and
            continuous nodes; lower, upper: (R, N); mimic_multiplier, mimic_offset: (R, N);
        parents, mimic_source: (N,); joint_nodes: (J,); end_effectors: (K,);
        link_lengths, frame_yaw, link_direction: (R, N), for the planar fast path.
    """

    trees: list[KinematicTree]
    parents: Tensor
    layout: LevelLayout
    chain: bool
    planar: bool
    constants: JointConstants
    rotates: Tensor
    slides: Tensor
    wraps: Tensor
    lower: Tensor
    upper: Tensor
    mimic_source: Tensor
    mimic_multiplier: Tensor
    mimic_offset: Tensor
    joint_nodes: Tensor
    end_effectors: Tensor
    ancestors: Tensor
    link_lengths: Tensor
    frame_yaw: Tensor
    link_direction: Tensor

    @classmethod
    def from_trees(
        cls, trees: Sequence[KinematicTree], dtype: torch.dtype = torch.float64
    ) -> TreeGroup:
        """``trees`` (one :func:`group_key`) as a group: a view of their :class:`RobotTable`."""
        return RobotTable(trees).group(range(len(trees)), dtype)

    @property
    def n_nodes(self) -> int:
        return int(self.parents.shape[0])

    @property
    def n_joints(self) -> int:
        return int(self.joint_nodes.shape[0])

    @property
    def dtype(self) -> torch.dtype:
        return self.constants.offset.dtype

    @property
    def ee(self) -> int:
        """The primary EE (planar datasets and planar IK)."""
        return self.trees[0].primary_end_effector

    @property
    def bounded(self) -> bool:
        """Every joint has finite limits (no unbounded prismatic joint)."""
        return bool(torch.isfinite(self.lower).all() and torch.isfinite(self.upper).all())

    @cached_property
    def mimic_nodes(self) -> Tensor:
        """(M,) the nodes of mimic joints."""
        return torch.nonzero(self.mimic_source >= 0).squeeze(-1)

    @property
    def has_mimic(self) -> bool:
        return bool(self.mimic_nodes.numel())

    def mimic(self, robot: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The mimic map of :func:`joints_to_nodes` for robots ``robot`` (B,), the mimic
        nodes last: (M,), (M,), (B, M), (B, M)."""
        nodes = self.mimic_nodes
        return (
            nodes,
            self.mimic_source[nodes],
            self.mimic_multiplier[:, nodes].index_select(0, robot),
            self.mimic_offset[:, nodes].index_select(0, robot),
        )

    def node_positions(self, robot: Tensor, joint_positions: Tensor) -> Tensor:
        """(B, J) joint positions → (B, N) node positions: mimic joints follow their
        source, ``none`` nodes are 0."""
        mimic = self.mimic(robot) if self.has_mimic else None
        return joints_to_nodes(joint_positions, self.joint_nodes, self.n_nodes, mimic, dim=-1)

    def sample_constants(self, robot: Tensor) -> JointConstants:
        """The joint constants of each sample's robot, broadcast (not gathered) when every
        sample has the same robot."""
        if len(self.trees) == 1:
            return self.constants
        if robot.numel() and bool((robot == robot[0]).all()):
            return self.constants.take(robot[:1])
        return self.constants.take(robot)

    def frames(self, robot: Tensor, q: Tensor) -> Frames:
        """Every node's frame for (robot index (B,), node positions (B, N))."""
        if self.planar:
            return planar_to_frames(*self.planar_frames(robot, q))
        rotation, position = self.sample_constants(robot).local(q.T.contiguous())
        return batch_first(*compose(rotation, position, self.layout))

    def planar_frames(self, robot: Tensor, q: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Headings and positions (B, N) each, for planar groups."""
        return planar_frames(
            q,
            self.link_lengths.index_select(0, robot),
            self.frame_yaw.index_select(0, robot),
            self.link_direction.index_select(0, robot),
            self.parents,
            self.layout,
            self.chain,
        )

    def fk(self, robot: Tensor, joint_positions: Tensor) -> Frames:
        """(B, N) frames for joint positions (B, J)."""
        return self.frames(robot, self.node_positions(robot, joint_positions))

    def positions(self, robot: Tensor, joint_positions: Tensor) -> Tensor:
        """(B, N, 3) node positions for joint positions (B, J)."""
        q = self.node_positions(robot, joint_positions)
        if self.planar:  # positions only: no rotation matrices
            _, x, y = self.planar_frames(robot, q)
            return torch.stack([x, y, torch.zeros_like(x)], -1)
        return self.frames(robot, q).position

    def within_limits(self, robot: Tensor, q_nodes: Tensor) -> Tensor:
        """(B,) bool: every node position inside its limits (continuous joints: any)."""
        lower, upper = self.lower.index_select(0, robot), self.upper.index_select(0, robot)
        return ((q_nodes >= lower) & (q_nodes <= upper)).all(-1)


def forward_kinematics(tree: KinematicTree, joint_positions: Tensor) -> Frames:
    """Frames of every node of ``tree`` for a batch of joint positions.

    Shapes:
        joint_positions: (B, J), radians or metres, joints in pre-order (``tree.joint_nodes``;
            ``tree.dof_names`` names them).
        returns: rotation (B, N, 3, 3), position (B, N, 3) metres in the base frame;
            ``[:, tree.end_effectors]`` are the EEs.
    """
    if joint_positions.ndim != 2 or joint_positions.shape[-1] != tree.n_joints:
        raise InputError(
            f"expected joint positions of shape (B, {tree.n_joints}), "
            f"got {tuple(joint_positions.shape)}"
        )
    group = _one_group(tree, joint_positions.dtype)
    robot = torch.zeros(joint_positions.shape[0], dtype=torch.long)
    return group.fk(robot, joint_positions)


@lru_cache(maxsize=64)
def _one_group(tree: KinematicTree, dtype: torch.dtype) -> TreeGroup:
    """The dense group of one tree (kept: a batch of poses of one robot is the common call,
    and flattening costs as much as FK of a few thousand poses)."""
    return TreeGroup.from_trees([tree], dtype=dtype)


def frame_poses(
    tree: KinematicTree, joint_positions: Tensor, base_pose: Tensor | None = None
) -> Frames:
    """Poses of every frame the robot's file names (:attr:`KinematicTree.source`: MJCF
    bodies and sites, in ``tree.source.frame_names`` order) for a batch of joint positions.

    Shapes:
        joint_positions: (B, J) as :func:`forward_kinematics`.
        base_pose: (B, 7) or (7,) ``x y z qw qx qy qz``, the floating base's pose in the
            world (MuJoCo's free-joint qpos); ``None``: the base frame.
        returns: rotation (B, F, 3, 3), position (B, F, 3) metres.
    """
    if tree.source is None:
        raise InputError(f"{printable(tree.name)} names no frames (it was not read from MJCF)")
    source = tree.source
    nodes = forward_kinematics(tree, joint_positions)
    # Composed in the kernel's layout, batch last ((3, 3, N, B): elementwise ops over the
    # batch; batched 3x3 matmuls and batch-first gathers are several times slower).
    batch, dtype = joint_positions.shape[0], joint_positions.dtype
    rotation = nodes.rotation.permute(2, 3, 1, 0)  # (3, 3, N, B)
    position = nodes.position.permute(2, 1, 0)  # (3, N, B)
    eye = torch.eye(3, dtype=dtype)[:, :, None, None].expand(3, 3, 1, batch)
    rotation = torch.cat([rotation, eye], 2)  # node -1 (the base) last
    position = torch.cat([position, torch.zeros(3, 1, batch, dtype=dtype)], 1)
    owner = torch.as_tensor(np.where(source.frame_node < 0, tree.n_nodes, source.frame_node))
    local_r = torch.as_tensor(source.frame_rotation, dtype=dtype).permute(1, 2, 0)  # (3, 3, F)
    local_t = torch.as_tensor(source.frame_xyz, dtype=dtype).T  # (3, F)
    r, p = rotation[:, :, owner], position[:, owner]  # (3, 3, F, B), (3, F, B)
    frames = batch_first(
        sum(r[:, k, None] * local_r[k, None, :, :, None] for k in range(3)),
        p + sum(r[:, k] * local_t[k, None, :, None] for k in range(3)),
    )
    if base_pose is None:
        return frames
    pose = torch.as_tensor(base_pose, dtype=dtype).expand(batch, 7)
    r0 = quaternion_to_matrix(pose[:, 3:])[:, None]
    return Frames(
        r0 @ frames.rotation, pose[:, None, :3] + (r0 @ frames.position[..., None])[..., 0]
    )


def group_trees(trees: Sequence[KinematicTree]) -> list[list[int]]:
    """Indices of ``trees`` grouped by :func:`group_key`, groups in first-seen order."""
    groups: dict[tuple, list[int]] = {}
    for i, tree in enumerate(trees):
        groups.setdefault(group_key(tree), []).append(i)
    return list(groups.values())


def tree_groups(
    trees: Sequence[KinematicTree], dtype: torch.dtype = torch.float64
) -> list[tuple[list[int], TreeGroup]]:
    """``trees`` as dense groups: (indices into ``trees``, their :class:`TreeGroup`) for
    each :func:`group_key`, in first-seen order."""
    table = RobotTable(trees)
    return [(members, table.group(members, dtype)) for members in group_trees(trees)]
