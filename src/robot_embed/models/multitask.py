"""Multi-task learning of forward and inverse kinematics on shared embeddings (paper §III-C),
for any robot: three models on one base (:class:`MultiTaskModel`), of which the encoders'
config (saved with the run) chooses one (:func:`multitask_model`).

- **The paper's** (:class:`PaperMultiTask`; node features ``paper``: the planar reacher):
  FK is an MLP of the pooled structure and pose embeddings, ``[z_s, z_p]`` → the primary
  EE's (x, y); IK an MLP of ``[z_s, (x, y)]`` → a pose embedding that the pose decoder
  turns into joint angles.
- **Spatial, tree** (:class:`TreeMultiTask`; node features ``spatial``, tree encoders):
  every EE's position and orientation. The paper's heads read one pooled embedding per
  robot, so their error grows with the chain (the planar larger tree: 2 / 13 / 49 mm for 2 /
  3 / 4 joints). Here the FK head reads each node's state in the structure encoder and the
  structure embedding (by default not the joint's raw features: the FK loss is what
  teaches the encoder each joint's geometry; ``fk_features`` adds them and a linear path
  from them to the parameters, for closed chains, whose loops amplify every millimetre of
  the learned geometry), predicts the joint's parameters (fixed rotation, axis, offset),
  applies the one formula of every joint type
  (:func:`~robot_embed.models.heads.joint_transforms`) to the joint's sin, cos and stroke,
  and composes the results along the tree exactly as FK does: the network learns what one
  joint is, the tree adds them up, for any number of joints or branches. IK keeps
  the paper's shape: targets (laid on the EE nodes and encoded by message passing) and the
  structure embedding map to a pose embedding that the pose decoder turns into joint
  positions; it is also pulled toward the pose encoder's embedding of the true pose.
- **Spatial, MLP baseline** (:class:`SlotMultiTask`): the paper's pooled heads, one slot
  per EE (position and orientation), reading zero-padded node features and EE slots.

A target of an arm has several solutions, and one deterministic answer trained on the
poses that produced the targets averages them. With ``hypotheses`` H > 1 the spatial tree
model's decoder answers H joint configurations at once (one message-passing pass; a
readout of H configurations per node) and a head scores them: a mixture trained with a
relaxed winner-take-all loss (the hypothesis nearest the true pose takes the loss, so that
each covers one of its modes) and a cross-entropy on which one won. We chose it over a
conditional flow or a noise-conditioned decoder because it costs one decoder pass at
training and at inference (a flow needs its invertible stack, a noise-conditioned decoder
one pass per draw), and because its scores give the one-shot answer (the top one) and an
order for seeding the exact solver.

Every spatial EE has a target position; its orientation is optional (training hides it on
half the samples, so the model takes either). A model predicts
(:meth:`~MultiTaskModel.predict`); :func:`multitask_objective` beside it scores the
predictions.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import (
    TreeBatch,
    spatial_pose_features,
    spatial_structure_features,
)
from robot_embed.config.models import EncoderConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import Frames, wrap_angle
from robot_embed.kinematics.table import FlatTrees, flat_forward_kinematics
from robot_embed.models.encoders import TreeEncoder, build_decoder, build_encoder
from robot_embed.models.heads import (
    IDENTITY6,
    JOINT_PARAMETERS,
    LATENT_WEIGHT,
    RELAXATION,
    SCORE_WEIGHT,
    TARGET_FEATURES,
    EETargets,
    columns6,
    compose_links,
    joint_transforms,
    pose_mae,
    relative_frames,
    rotation_from_6d,
    winners,
)
from robot_embed.models.loop_closure import close_loops, loop_rows, node_values
from robot_embed.models.message_passing import mlp
from robot_embed.models.objectives import features_to_angles

#: The range of a closed chain's log error scales (:class:`Spread`): 1e-7 to 55 m or rad (a
#: scale learns no further where its errors vanish; the closure's weights stay finite).
SPREAD_RANGE = (-16.0, 4.0)


class MultiTaskModel(nn.Module, ABC):
    """Structure and pose encoders with FK and IK heads: what the three setups of the
    module's docstring share. :func:`multitask_model` builds the one of the encoders'
    node features and kind: :class:`PaperMultiTask`, :class:`TreeMultiTask` or
    :class:`SlotMultiTask`.

    ``forward`` returns ``(loss, metrics)`` like every objective.
    """

    #: The paper's setup: the primary EE in the plane, pooled heads.
    paper = False
    #: The spatial tree setup: FK composed along the tree, targets on the tree.
    tree = False
    #: IK answers per target.
    hypotheses = 1

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
    ) -> None:
        super().__init__()
        if structure.features != pose.features:
            raise InputError(
                f"both encoders need the same node features (structure: {structure.features}, "
                f"pose: {pose.features})"
            )
        self.structure_config, self.pose_config = structure, pose
        self.weights, self.ik_loss = weights, ik_loss
        self.width = max(structure.hidden_dim, pose.hidden_dim)
        self.structure_encoder = build_encoder(structure)
        self.pose_encoder = build_encoder(pose)

    # ------------------------------------------------------------------ what each setup defines
    def end_effectors(self, batch: TreeBatch) -> tuple[Tensor, Tensor]:
        """The EEs the model predicts, as (tree (E,), rank among its EEs (E,)): every EE of
        every tree."""
        return batch.flat.ee_graph, batch.flat.ee_rank

    def embed_structures(self, structure_batch: TreeBatch) -> tuple[Tensor, Tensor | None]:
        """(embeddings (U, D_s), node states (N_u, H) for the spatial tree model, else None)."""
        return self.structure_encoder(structure_batch), None

    @abstractmethod
    def poses_of_end_effectors(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor, Links | None]:
        """FK (arguments as :meth:`forward_kinematics`), and the links it composed (the
        spatial tree model's; else ``None``)."""

    @abstractmethod
    def _inverse(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """(pose features (H, N, F_p), the pose embedding they decode from (B, D_p) where
        it is pulled toward the pose encoder's, the hypotheses' scores (B, H) or None)."""

    # ------------------------------------------------------------------ shared
    def forward_kinematics(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor]:
        """Predicted poses of the EEs of :meth:`end_effectors`: positions (E, 3), rotations
        (E, 3, 3) (the paper's heads: z = 0 and no rotation, NaN).

        ``z_structure`` (B, D_s) per pose tree; ``node_map`` (N,) the row of each pose node
        in the structure batch's nodes (its node states ``structure_nodes``).
        """
        position, rotation, _ = self.poses_of_end_effectors(
            z_structure, structure_nodes, node_map, pose_batch
        )
        return position, rotation

    def inverse_kinematics(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor | None]:
        """Node positions (H, N) of every IK hypothesis that puts the EEs of
        :meth:`end_effectors` on their ``targets`` (rows in that order; the pose batch gives
        the trees, its own features are not read), and their scores (B, H) (None for a
        one-shot model, H = 1)."""
        features, _, scores = self._inverse(z_structure, targets, pose_batch)
        return self._positions(features, pose_batch), scores

    def _positions(self, features: Tensor, pose_batch: TreeBatch) -> Tensor:
        """Decoded pose features (H, N, F_p) → node positions (H, N)."""
        return features_to_angles(features, self.pose_config.feature_key, pose_batch)

    def predict(
        self,
        structure_batch: TreeBatch,
        inverse: Tensor,
        pose_batch: TreeBatch,
        targets: EETargets,
    ) -> Predictions:
        """Everything :func:`multitask_objective` scores, for the pose trees ``pose_batch``
        (``inverse`` (B,): each one's tree in ``structure_batch``) and the targets of their
        EEs (rows as :meth:`end_effectors`)."""
        z_unique, nodes = self.embed_structures(structure_batch)
        z_structure = z_unique[inverse]
        node_map = pose_batch.rows_in(structure_batch, inverse)
        fk_position, fk_rotation, links = self.poses_of_end_effectors(
            z_structure, nodes, node_map, pose_batch
        )
        features, z_ik, scores = self._inverse(z_structure, targets, pose_batch)
        return Predictions(
            self.paper,
            fk_position,
            fk_rotation,
            links,
            self._positions(features, pose_batch),
            scores,
            z_ik,
            None if z_ik is None else self.pose_encoder(pose_batch),
        )

    def forward(
        self,
        structure_batch: TreeBatch,
        inverse: Tensor,
        pose_batch: TreeBatch,
        true_positions: Tensor,
        targets: EETargets,
    ) -> tuple[Tensor, dict[str, float]]:
        """``(loss, metrics)``: :func:`multitask_objective` of :meth:`predict`.
        ``true_positions`` (N,) are the node positions of the true poses."""
        predictions = self.predict(structure_batch, inverse, pose_batch, targets)
        return multitask_objective(
            predictions, pose_batch, true_positions, targets, self.weights, self.ik_loss
        )


class PaperMultiTask(MultiTaskModel):
    """The paper's model (node features ``paper``): FK an MLP of ``[z_s, z_p]`` → the
    primary EE's (x, y); IK an MLP of ``[z_s, (x, y)]`` → a pose embedding that the pose
    decoder turns into joint angles."""

    paper = True

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
    ) -> None:
        super().__init__(structure, pose, weights, ik_loss)
        d_s, d_p, width = structure.embedding_dim, pose.embedding_dim, self.width
        self.fk_head = mlp([d_s + d_p, width, width, 2])
        self.ik_head = mlp([d_s + 2, width, width, d_p])
        self.pose_decoder = build_decoder(pose)

    def end_effectors(self, batch: TreeBatch) -> tuple[Tensor, Tensor]:
        """Each tree's primary EE alone."""
        trees = torch.arange(batch.flat.num_graphs, device=batch.primary_ee.device)
        return trees, torch.zeros_like(trees)

    def poses_of_end_effectors(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor, None]:
        out = self.fk_head(torch.cat([z_structure, self.pose_encoder(pose_batch)], -1))
        position = torch.cat([out, out.new_zeros(out.shape[0], 1)], -1)
        return position, out.new_full((out.shape[0], 3, 3), torch.nan), None

    def _inverse(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, None, None]:
        """No pull toward the pose encoder's embedding: the paper has none."""
        z_pose = self.ik_head(torch.cat([z_structure, targets.position[:, :2]], -1))
        return self.pose_decoder(z_pose, pose_batch)[None], None, None


class TreeMultiTask(MultiTaskModel):
    """The spatial tree model (node features ``spatial``, tree encoders): FK composed along
    the tree from learned joints, IK from targets laid on the tree, optionally H
    hypotheses and a closed chain's passive joints (see the module's docstring)."""

    tree = True

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
        hypotheses: int = 1,
        passive_head: bool = False,
        fk_features: bool = False,
    ) -> None:
        super().__init__(structure, pose, weights, ik_loss)
        d_s, d_p, width = structure.embedding_dim, pose.embedding_dim, self.width
        n_struct = structure.n_features
        self.hypotheses = hypotheses
        #: A model that knows the loops (loop edges) closes them on its learned kinematics
        #: when it predicts (:func:`~robot_embed.models.loop_closure.close_loops`); in
        #: training the passive head learns the true passive joints instead.
        self.closes_loops = passive_head and structure.loop_edges
        # The FK head reads each node's state in the structure encoder and the structure
        # embedding; with ``fk_features`` also the joint's own features, and a linear path
        # from them to its parameters (which are linear in them: the fit the closed chains'
        # loops amplify is reached sooner, the encoder taught less by FK).
        own = n_struct if fk_features else 0
        self.fk_head = mlp([own + structure.hidden_dim + d_s, width, width, JOINT_PARAMETERS])
        self.fk_linear = nn.Linear(n_struct, JOINT_PARAMETERS) if fk_features else None
        self.target_encoder = TreeEncoder(structure, n_struct + TARGET_FEATURES)
        # The decoder reads each node's structure features and its state in the target
        # encoder (the targets laid on the EEs, spread through the tree).
        context = n_struct + structure.hidden_dim
        if hypotheses == 1:
            self.pose_decoder = build_decoder(pose, context=context)
        else:  # each node's state, then a nonlinear readout of H configurations
            self.pose_decoder = build_decoder(pose, 2 * pose.hidden_dim, context)
            self.hypothesis_readout = nn.Sequential(
                nn.SiLU(), nn.Linear(2 * pose.hidden_dim, hypotheses * pose.n_features)
            )
            self.hypothesis_score = mlp([d_p, width, hypotheses])
        # The tree's FK reads joint positions directly, so nothing here trains the pose
        # encoder: it stays as pretrained, and IK's embedding is pulled toward it.
        self.pose_encoder.requires_grad_(False)
        #: Closed chains' passive joints, predicted from the inputs (``passive_head``).
        self.passive_encoder: TreeEncoder | None = None
        self.passive_head: nn.Module | None = None
        if passive_head:
            self.passive_encoder = TreeEncoder(pose, pose.n_features + n_struct)
            self.passive_head = mlp([pose.hidden_dim + structure.hidden_dim, width, 3])
        #: How far the passive head's guess of each joint is off (log of its mean absolute
        #: error, from the head's states) and how far each tree's learned loops miss at the
        #: true pose (from its structure embedding): the closure holds a joint toward its
        #: guess by their ratio (:func:`~robot_embed.models.loop_closure.close_loops`'
        #: ``prior``), so a well-guessed joint on short levers (a leg's ankle behind its
        #: rod) is not moved by the learned geometry's millimetres. Both read detached
        #: inputs and learn by their own likelihood alone.
        self.passive_spread: nn.Module | None = None
        self.loop_spread: nn.Module | None = None
        if self.closes_loops:
            self.passive_spread = mlp([pose.hidden_dim + structure.hidden_dim, width, 1])
            self.loop_spread = mlp([d_s, width, 1])
        # The target encoder embeds into the structure embedding's width.
        self.ik_head = mlp([2 * d_s, width, width, d_p])

    def embed_structures(self, structure_batch: TreeBatch) -> tuple[Tensor, Tensor]:
        return self.structure_encoder.encode(structure_batch)

    def poses_of_end_effectors(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor, Links]:
        links = self.node_frames(z_structure, structure_nodes, node_map, pose_batch)
        ee = pose_batch.flat.ee
        return links.frames.position[ee], links.frames.rotation[ee], links

    def node_frames(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> Links:
        """The predicted frame of every node of ``pose_batch`` (arguments as
        :meth:`forward_kinematics`): learned joint transforms composed along the tree, a
        closed chain's passive joints predicted (and out of training, its loops closed on
        the learned transforms, if the model knows them)."""
        assert structure_nodes is not None
        flat = pose_batch.flat
        states = torch.cat([structure_nodes[node_map], z_structure[flat.graph]], -1)
        if self.fk_linear is None:
            parameters = self.fk_head(states)
        else:
            own = spatial_structure_features(flat, states.dtype)
            parameters = self.fk_head(torch.cat([own, states], -1)) + self.fk_linear(own)
        joints, read = self._passive_joints(structure_nodes[node_map], pose_batch)
        spread = None
        if self.passive_spread is not None and self.loop_spread is not None and read is not None:
            spread = Spread(
                self.passive_spread(read.detach())[:, 0],
                self.loop_spread(z_structure.detach())[:, 0],
            )
        if self.closes_loops and not self.training:
            prior = None if spread is None else spread.prior(flat.graph).detach()
            joints = close_loops(parameters, joints, flat, prior=prior)
        frames, rotation, translation = compose_links(*joint_transforms(parameters, joints), flat)
        guessed = self.passive_head is not None
        return Links(frames, rotation, translation, parameters, joints, guessed, spread)

    def _passive_joints(
        self, structure_nodes: Tensor, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor | None]:
        """The pose features (N, 3) that FK composes: a closed chain's passive joints, which
        its pose leaves out (the inputs set them through the loops), predicted by message
        passing over the inputs and the structure (along the loops too, with loop edges);
        every other joint's as given. And the states the head read (``None`` without)."""
        x, flat = pose_batch.x, pose_batch.flat
        if self.passive_encoder is None or not bool(flat.passive.any()):
            return x, None
        assert self.passive_head is not None
        inputs = torch.cat([x, spatial_structure_features(flat, x.dtype)], -1)
        _, states = self.passive_encoder.encode(pose_batch.with_x(inputs))
        states = torch.cat([states, structure_nodes], -1)
        raw = self.passive_head(states)
        turn = raw[:, :2] / raw[:, :2].norm(dim=-1, keepdim=True).clamp(min=1e-6)
        rotates, slides = flat.rotates[:, None], flat.slides[:, None]
        predicted = torch.cat(
            [
                torch.where(rotates, turn, turn.new_tensor([0.0, 1.0])),
                torch.where(slides, raw[:, 2:], torch.zeros_like(raw[:, 2:])),
            ],
            -1,
        )
        return torch.where(flat.passive[:, None], predicted, x), states

    def _inverse(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        flat = pose_batch.flat
        structure_x = spatial_structure_features(flat, z_structure.dtype)
        laid = structure_x.new_zeros((flat.num_nodes, TARGET_FEATURES))
        laid[flat.ee] = targets.features().to(laid.dtype)
        z_target, states = self.target_encoder.encode(
            pose_batch.with_x(torch.cat([structure_x, laid], -1))
        )
        z_pose = self.ik_head(torch.cat([z_structure, z_target], -1))
        context = torch.cat([structure_x, states], -1)
        features = self.pose_decoder(z_pose, pose_batch, context)
        if self.hypotheses == 1:
            return features[None], z_pose, None
        features = self.hypothesis_readout(features).unflatten(-1, (self.hypotheses, -1))
        return features.transpose(0, 1), z_pose, self.hypothesis_score(z_pose)


class SlotMultiTask(MultiTaskModel):
    """The spatial MLP baseline: the paper's pooled heads, one slot per EE (position and
    orientation), reading zero-padded node features and EE slots, for robots of up to
    ``max_end_effectors`` EEs."""

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
        max_end_effectors: int = 1,
    ) -> None:
        super().__init__(structure, pose, weights, ik_loss)
        d_s, d_p, width = structure.embedding_dim, pose.embedding_dim, self.width
        self.max_ee = max_end_effectors
        self.fk_head = mlp([d_s + d_p, width, width, 9 * max_end_effectors])
        self.target_encoder = mlp([TARGET_FEATURES * max_end_effectors, width, d_s])
        self.pose_decoder = build_decoder(pose)
        # The target encoder embeds into the structure embedding's width.
        self.ik_head = mlp([2 * d_s, width, width, d_p])

    def _check_slots(self, batch: TreeBatch) -> None:
        flat = batch.flat
        if flat.ee.numel() and int(flat.ee_rank.max()) >= self.max_ee:
            raise InputError(
                f"the MLP baseline was built for robots of up to {self.max_ee} end effectors; "
                "use a tree model for this robot"
            )

    def poses_of_end_effectors(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor, None]:
        self._check_slots(pose_batch)
        out = self.fk_head(torch.cat([z_structure, self.pose_encoder(pose_batch)], -1))
        slots = out.view(-1, self.max_ee, 9)[pose_batch.flat.ee_graph, pose_batch.flat.ee_rank]
        return slots[:, 6:], rotation_from_6d(slots[:, :6] + slots.new_tensor(IDENTITY6)), None

    def _inverse(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor, None]:
        self._check_slots(pose_batch)
        flat = pose_batch.flat
        structure_x = spatial_structure_features(flat, z_structure.dtype)
        slots = structure_x.new_zeros((flat.num_graphs, self.max_ee, TARGET_FEATURES))
        slots[flat.ee_graph, flat.ee_rank] = targets.features().to(slots.dtype)
        z_target = self.target_encoder(slots.flatten(1))
        z_pose = self.ik_head(torch.cat([z_structure, z_target], -1))
        return self.pose_decoder(z_pose, pose_batch)[None], z_pose, None


def multitask_model(
    structure: EncoderConfig,
    pose: EncoderConfig,
    weights: tuple[float, float],
    ik_loss: str,
    max_end_effectors: int = 1,
    hypotheses: int = 1,
    passive_head: bool = False,
    fk_features: bool = False,
) -> MultiTaskModel:
    """The multi-task model of the encoders' node features and kind: the paper's
    (``paper`` features), the spatial tree model (a tree structure encoder), or the MLP
    baseline with ``max_end_effectors`` EE slots. ``hypotheses`` > 1 (IK answers per
    target), ``passive_head`` (closed chains' passive joints) and ``fk_features`` (the FK
    head reads each joint's own features) are the tree model's."""
    tree = structure.kind == "tree" and structure.features != "paper"
    if hypotheses > 1 and not tree:
        raise InputError(
            "IK hypotheses need a spatial tree model; the paper's model and the MLP "
            "baseline answer one"
        )
    if structure.features == "paper":
        return PaperMultiTask(structure, pose, weights, ik_loss)
    if tree:
        return TreeMultiTask(
            structure, pose, weights, ik_loss, hypotheses, passive_head, fk_features
        )
    return SlotMultiTask(structure, pose, weights, ik_loss, max_end_effectors)


@dataclass
class Links:
    """The spatial tree model's composed kinematics of a batch: every node's predicted
    frame, its transform in its parent's frame (rotation (N, 3, 3), translation (N, 3)),
    the learned joint parameters (N, 12) and the pose features (N, 3) composed (a closed
    chain's passive joints as the model predicts them; ``guessed``: by a passive head)."""

    frames: Frames
    rotation: Tensor
    translation: Tensor
    parameters: Tensor
    joints: Tensor
    guessed: bool
    spread: Spread | None = None


@dataclass
class Spread:
    """A closed-chain model's own error scales (logs of mean absolute errors): of the
    passive head's guess of each node's joint (N,: radians or metres) and of each tree's
    learned loop rows at the true pose (B,: metres)."""

    passive: Tensor
    loops: Tensor

    def prior(self, graph: Tensor) -> Tensor:
        """(N,) the closure's weight of each node's guess: (loop scale / its scale)²."""
        loops, passive = (t.clamp(*SPREAD_RANGE) for t in (self.loops, self.passive))
        return torch.exp(2.0 * (loops[graph] - passive))


@dataclass
class Predictions:
    """What the model predicts for a batch of poses and their EE targets.

    Shapes: fk_position (E, 3) and fk_rotation (E, 3, 3) of the EEs the model predicts
    (``paper``: each tree's primary EE, z = 0, no rotation); links (spatial tree model,
    else ``None``): every node's predicted frame, and its transform in its parent's frame
    (rotation (N, 3, 3), translation (N, 3)); ik_positions (H, N) the node positions of
    every IK hypothesis and their scores (B, H) (``None`` for one); z_ik (B, D_p) the pose
    embedding IK decodes from and z_pose (B, D_p) the pose encoder's of the true pose (both
    ``None`` in the paper's setup, which has no pull between them).
    """

    paper: bool
    fk_position: Tensor
    fk_rotation: Tensor
    links: Links | None
    ik_positions: Tensor
    scores: Tensor | None
    z_ik: Tensor | None
    z_pose: Tensor | None


def spread_terms(links: Links, frames: Frames, true: Tensor, q: Tensor, flat: FlatTrees) -> dict:
    """The Laplace likelihoods (``|x| / b + log b``, means) that teach a closed-chain
    model's error scales (:class:`Spread`): of its passive head's guess against the true
    passive joints ``q`` (node positions), and of its learned loop rows (the frame loops')
    at the true pose (``frames`` of the pose features ``true``). The errors are detached:
    the scales learn how far off the rest is, and teach it nothing."""
    assert links.spread is not None
    passive = flat.passive
    guessed = node_values(links.joints, flat)
    miss = torch.where(flat.rotates, wrap_angle(guessed - q), guessed - q)[passive]
    rows, frame_rows = loop_rows(frames, links.parameters, true, flat)
    tree = torch.arange(flat.num_graphs, device=rows.device)[:, None].expand_as(rows)
    return {
        "passive_spread": _laplace(miss.detach(), links.spread.passive[passive]),
        "loop_spread": _laplace(rows[frame_rows].detach(), links.spread.loops[tree[frame_rows]]),
    }


def _laplace(error: Tensor, log_scale: Tensor) -> Tensor:
    """Mean negative log likelihood of ``error`` under Laplace scales ``exp(log_scale)``
    (clamped to :data:`SPREAD_RANGE`)."""
    if error.numel() == 0:
        return log_scale.sum() * 0.0
    log_scale = log_scale.clamp(*SPREAD_RANGE)
    return (error.abs().to(log_scale.dtype) * torch.exp(-log_scale) + log_scale).mean()


def multitask_objective(
    predictions: Predictions,
    pose_batch: TreeBatch,
    true_positions: Tensor,
    targets: EETargets,
    weights: tuple[float, float],
    ik_loss: str,
) -> tuple[Tensor, dict[str, float]]:
    """The multi-task loss and its metrics: w_FK · FK + w_IK · IK (paper §III-C), and in
    the spatial setups a pull of IK's pose embedding toward the true pose's inside the IK
    term.

    FK: the mean absolute error of the predicted EE poses (the paper's: the primary EE's
    x and y), or the spatial tree model's every link, in the base frame and in its parent's
    (each joint's transform gets its own signal, whatever the joints before it predict;
    exact FK of the true pose gives both). IK: on the joint positions of the hypothesis
    nearest the true pose (relaxed winner-take-all over H > 1, with a cross-entropy
    teaching the scores which one won), on the EE poses it reaches by exact FK, or both
    (``ik_loss``); the EE terms are metrics otherwise. A closed chain's error scales learn
    beside them (:func:`spread_terms`): their likelihoods are in the tensor returned, not in
    the ``loss`` metric.
    """
    p, flat = predictions, pose_batch.flat
    joints = flat.joint_column >= 0
    scales: Tensor | float = 0.0  # a closed chain's error scales' likelihoods
    dims = 2 if p.paper else 3  # the paper's EE lies in the plane
    fk_pos = (p.fk_position[:, :dims] - targets.position[:, :dims]).abs().mean()
    metrics: dict[str, Tensor] = {}
    if p.links is not None:
        frames, rotation, translation = p.links.frames, p.links.rotation, p.links.translation
        with torch.no_grad():  # every node's true position, mimic joints following theirs
            q = true_positions.to(frames.position.dtype)
            exact = flat_forward_kinematics(flat, q)
            local_r, local_t = relative_frames(exact, flat.parent)
        fk_loss = 0.0
        if p.links.guessed and bool(flat.passive.any()):
            # A closed chain's learned transforms compose the true passive joints (so each
            # transform is the joint's, not a correction of the passive head's guess), and
            # the head learns the passive joints themselves.
            true = spatial_pose_features(q, flat.rotates, flat.slides)
            guess = p.links.joints
            metrics["passive_mae"] = (guess - true).abs()[flat.passive].mean()
            fk_loss = metrics["passive_mae"]
            teacher = torch.where(flat.passive[:, None], true, guess)
            frames, rotation, translation = compose_links(
                *joint_transforms(p.links.parameters, teacher), flat
            )
            if p.links.spread is not None:  # the scales the closure weighs the guess by
                metrics |= spread_terms(p.links, frames, teacher, q, flat)
                scales = metrics["passive_spread"] + metrics["loop_spread"]
        fk_loss = fk_loss + pose_mae(
            frames.position, frames.rotation, exact.position, exact.rotation
        )
        fk_loss = fk_loss + pose_mae(translation, rotation, local_t, local_r)
        # Each moving joint's axis, before it is normalised: through the unit axis alone an
        # axis that starts out reversed sits on a saddle (the normalisation has no gradient
        # along the axis), where a joint whose position is given (an input, or a passive
        # joint composed from the truth) cannot turn the other way.
        moves = flat.rotates | flat.slides
        raw_axis = p.links.parameters[moves, 6:9]
        metrics["axis_mae"] = (raw_axis - flat.axis[moves].to(raw_axis.dtype)).abs().mean()
        fk_loss = fk_loss + metrics["axis_mae"]
    else:
        fk_loss = fk_pos
    if not p.paper:
        metrics["fk_rotation_mae"] = (
            (columns6(p.fk_rotation) - columns6(targets.rotation)).abs().mean()
        )
        if p.links is None:
            fk_loss = fk_loss + metrics["fk_rotation_mae"]
    difference = torch.where(
        flat.rotates, wrap_angle(p.ik_positions - true_positions), p.ik_positions - true_positions
    ).abs()
    winner = winners(difference, pose_batch, joints)
    nodes = torch.arange(flat.graph.numel(), device=winner.device)
    predicted = p.ik_positions[winner[flat.graph], nodes]
    ik_angles = difference[winner[flat.graph], nodes][joints].mean()
    angles = ik_angles
    if p.scores is not None:  # the relaxed winner-take-all, and which one won
        angles = (1.0 - RELAXATION) * ik_angles + RELAXATION * difference[:, joints].mean()
    rows = pose_batch.primary_ee if p.paper else flat.ee
    with torch.set_grad_enabled(torch.is_grad_enabled() and ik_loss != "angles"):
        q = torch.where(joints, predicted, torch.zeros_like(predicted))
        reached = flat_forward_kinematics(flat, q)
        ik_ee = (reached.position[rows, :dims] - targets.position[:, :dims]).abs().mean()
        ee, both = ik_ee, angles + ik_ee
        if not p.paper:  # and the orientations given
            miss = (columns6(reached.rotation[rows]) - columns6(targets.rotation)).abs().mean(-1)
            weight = targets.has_rotation.to(miss.dtype)
            ik_rot = (miss * weight).sum() / weight.sum().clamp(min=1)
            ee, both = ee + ik_rot, both + ik_rot
    ik = {"angles": angles, "ee": ee, "both": both}[ik_loss]
    if p.scores is not None:
        ik = ik + SCORE_WEIGHT * nn.functional.cross_entropy(p.scores, winner)
    if p.z_ik is not None and p.z_pose is not None:
        # IK predicts the pose embedding that the pose encoder gives the true pose (the
        # paper's IK in embedding space); the MLP baseline's pose encoder trains on it too,
        # the tree model's stays as pretrained (frozen).
        metrics["ik_latent_mae"] = (p.z_ik - p.z_pose).abs().mean()
        ik = ik + LATENT_WEIGHT * metrics["ik_latent_mae"]
    w_fk, w_ik = weights
    loss = w_fk * fk_loss + w_ik * ik
    metrics |= {"fk_mae_m": fk_pos, "ik_angle_mae_rad": ik_angles, "ik_ee_mae_m": ik_ee}
    # the scales' likelihoods (negative logs, below 0) join the step but not the "loss"
    # logged, which stays the FK and IK objective that the curves compare across models
    metrics = {k: v.item() for k, v in sorted(metrics.items())}
    return loss + scales, {"loss": loss.item(), **metrics}
