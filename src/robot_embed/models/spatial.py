"""Multi-task FK and IK of spatial robots: every EE, position and orientation.

The paper's heads read one pooled embedding per robot, so their error grows with the
chain (the planar larger tree: 2 / 13 / 49 mm for 2 / 3 / 4 joints). Here the tree model's
FK head reads each node's state in the structure encoder (not its raw features: the FK
loss is what teaches the encoder each joint's geometry), predicts the joint's parameters
(fixed rotation, axis, offset), applies the one formula of every joint type
(:func:`joint_transforms`) to the joint's sin, cos and stroke, and composes the results
along the tree exactly as FK does (:func:`~robot_embed.kinematics.fk.compose`): the
network learns what one joint is, the tree adds them up, for any number of joints or
branches. IK keeps the paper's shape: targets (laid on the EE nodes of the robot's tree
and encoded by message passing) and the structure embedding map to a pose embedding that
the pose decoder turns into joint positions; it is also pulled toward the pose encoder's
embedding of the true pose. The MLP baseline reads zero-padded node features and EE slots
instead.

A target of an arm has several solutions, and one deterministic answer trained on the
poses that produced the targets averages them. With ``hypotheses`` H > 1 the tree model's
decoder answers H joint configurations at once (one message-passing pass; a readout of H
configurations per node) and a head scores them: a mixture trained with a relaxed
winner-take-all loss (the hypothesis nearest the true pose takes the loss, so that each
covers one of its modes) and a cross-entropy on which one won. We chose it over a
conditional flow or a noise-conditioned decoder because it costs one decoder pass at
training and at inference (a flow needs its invertible stack, a noise-conditioned decoder
one pass per draw), and because its scores give the one-shot answer (the top one) and an
order for seeding the exact solver.

Every EE has a target position; its orientation is optional (training hides it on half
the samples, so the model takes either).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from robot_embed.batching.tree_batch import TreeBatch, spatial_structure_features
from robot_embed.configs import EncoderConfig
from robot_embed.errors import InputError
from robot_embed.kinematics.fk import Frames, batch_first, compose, wrap_angle
from robot_embed.kinematics.table import flat_forward_kinematics
from robot_embed.models.encoders import TreeEncoder, build_decoder, build_encoder
from robot_embed.models.message_passing import mlp
from robot_embed.models.objectives import features_to_angles

#: Per EE target: position (3), the first two columns of its rotation (6), has_rotation (1).
TARGET_FEATURES = 10
_IDENTITY6 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
#: Per node FK parameters: the joint's fixed rotation (6-D), axis (3) and offset (3).
_JOINT = 12
#: Weight of IK's pose-embedding term beside its angle and EE terms.
LATENT_WEIGHT = 0.1
#: Relaxed winner-take-all (Rupprecht et al. 2017): the share of the IK loss spread over
#: every hypothesis, so that none is left untrained; the winner takes the rest.
RELAXATION = 0.05
#: Weight of the cross-entropy that teaches the hypothesis scores which one wins.
SCORE_WEIGHT = 0.1


def skew(v: Tensor) -> Tensor:
    """(..., 3) → (..., 3, 3) the matrix of the cross product with ``v``."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    rows = [zero, -z, y, z, zero, -x, -y, x, zero]
    return torch.stack(rows, -1).view(*v.shape[:-1], 3, 3)


def joint_transforms(parameters: Tensor, pose_x: Tensor) -> tuple[Tensor, Tensor]:
    """Each node's transform in its parent's frame from its joint parameters (N, 12: fixed
    rotation as 6-D, axis, offset) and pose features (N, 3: sin, cos, stroke): rotation
    (N, 3, 3), translation (N, 3).

    The one formula of every joint type (Rodrigues): R = R0 (I + sin q K + (1 - cos q) K^2)
    with K the axis's cross-product matrix, t = offset + stroke R0 axis; fixed nodes have
    sin 0, cos 1 and stroke 0, prismatic ones sin 0 and cos 1, revolute ones stroke 0.
    """
    r0 = rotation_from_6d(parameters[:, :6] + parameters.new_tensor(_IDENTITY6))
    axis = nn.functional.normalize(parameters[:, 6:9], dim=-1, eps=1e-6)
    k = skew(axis)
    sin, cos, stroke = pose_x[:, 0, None, None], pose_x[:, 1, None, None], pose_x[:, 2, None]
    turn = torch.eye(3, dtype=k.dtype, device=k.device) + sin * k + (1.0 - cos) * (k @ k)
    slide = (r0 @ axis[..., None])[..., 0] * stroke
    return r0 @ turn, parameters[:, 9:12] + slide


def rotation_from_6d(values: Tensor) -> Tensor:
    """(..., 6) two columns → (..., 3, 3) rotations by Gram–Schmidt (Zhou et al. 2019)."""
    a, b = values[..., :3], values[..., 3:]
    x = nn.functional.normalize(a, dim=-1)
    y = nn.functional.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1)
    return torch.stack([x, y, torch.linalg.cross(x, y)], -1)


def columns6(rotation: Tensor) -> Tensor:
    """(..., 3, 3) → (..., 6): the first two columns."""
    return rotation[..., :2].transpose(-1, -2).reshape(*rotation.shape[:-2], 6)


def relative_frames(frames: Frames, parent: Tensor) -> tuple[Tensor, Tensor]:
    """Each node's frame in its parent's (the base frame for roots): rotation (N, 3, 3),
    translation (N, 3), from base-frame ``frames`` and ``parent`` (N,) (-1 at roots)."""
    has = (parent >= 0)[:, None]
    index = parent.clamp(min=0)
    eye = torch.eye(3, dtype=frames.rotation.dtype, device=frames.rotation.device)
    parent_r = torch.where(has[..., None], frames.rotation[index], eye)
    parent_p = torch.where(has, frames.position[index], torch.zeros_like(frames.position))
    inverse = parent_r.transpose(-1, -2)
    return inverse @ frames.rotation, (inverse @ (frames.position - parent_p)[..., None])[..., 0]


def _pose_mae(position: Tensor, rotation: Tensor, true_p: Tensor, true_r: Tensor) -> Tensor:
    """Mean absolute error of positions (metres) plus of the rotations' first two columns."""
    return (position - true_p).abs().mean() + (columns6(rotation) - columns6(true_r)).abs().mean()


def _winners(difference: Tensor, batch: TreeBatch, joints: Tensor) -> Tensor:
    """(B,) each tree's hypothesis nearest its true pose, by the summed joint errors
    ``difference`` (H, N) over the ``joints`` (N,) mask."""
    if difference.shape[0] == 1:
        return difference.new_zeros(batch.flat.num_graphs, dtype=torch.long)
    per_tree = difference.new_zeros((difference.shape[0], batch.flat.num_graphs))
    per_tree.index_add_(1, batch.flat.graph[joints], difference[:, joints])
    return per_tree.argmin(0)


class EETargets:
    """Every EE of a batch with its target, flat: rows follow ``flat.ee`` (trees in order,
    EEs in pre-order). Shapes: position (E, 3); rotation (E, 3, 3); has_rotation (E,)."""

    def __init__(self, position: Tensor, rotation: Tensor, has_rotation: Tensor) -> None:
        self.position, self.rotation, self.has_rotation = position, rotation, has_rotation

    def to(self, device: torch.device | str) -> EETargets:
        return EETargets(
            self.position.to(device), self.rotation.to(device), self.has_rotation.to(device)
        )

    def features(self) -> Tensor:
        """(E, 10) the targets as node inputs (a hidden orientation is zeros)."""
        flag = self.has_rotation.to(self.position.dtype)[:, None]
        return torch.cat([self.position, columns6(self.rotation) * flag, flag], -1)


class SpatialMultiTaskModel(nn.Module):
    """Structure and pose encoders (spatial features) with FK and IK heads for every EE.

    ``forward`` returns ``(loss, metrics)`` like every objective. ``max_end_effectors`` is
    the MLP baseline's number of EE slots (tree models take any number).
    """

    def __init__(
        self,
        structure: EncoderConfig,
        pose: EncoderConfig,
        weights: tuple[float, float],
        ik_loss: str,
        max_end_effectors: int = 1,
        hypotheses: int = 1,
    ) -> None:
        super().__init__()
        if structure.features != "spatial" or pose.features != "spatial":
            raise InputError("the spatial multi-task model needs spatial features on both encoders")
        self.structure_config, self.pose_config = structure, pose
        self.weights, self.ik_loss, self.max_ee = weights, ik_loss, max_end_effectors
        self.tree = structure.kind == "tree"
        if hypotheses > 1 and not self.tree:
            raise InputError("IK hypotheses need a tree model; the MLP baseline answers one")
        self.hypotheses = hypotheses
        d_s, d_p = structure.embedding_dim, pose.embedding_dim
        width = max(structure.hidden_dim, pose.hidden_dim)
        self.structure_encoder = build_encoder(structure)
        self.pose_encoder = build_encoder(pose)
        n_struct = structure.n_features
        if self.tree:
            self.fk_head = mlp([structure.hidden_dim + d_s, width, width, _JOINT])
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
        else:
            self.fk_head = mlp([d_s + d_p, width, width, 9 * max_end_effectors])
            self.target_encoder = mlp([TARGET_FEATURES * max_end_effectors, width, d_s])
            self.pose_decoder = build_decoder(pose)
        # The target encoder embeds into the structure embedding's width.
        self.ik_head = mlp([2 * d_s, width, width, d_p])

    # ------------------------------------------------------------------ pieces
    def _check_slots(self, batch: TreeBatch) -> None:
        if not self.tree and batch.flat.ee.numel() and int(batch.flat.ee_rank.max()) >= self.max_ee:
            raise InputError(
                f"the MLP baseline was built for robots of up to {self.max_ee} end effectors; "
                "use a tree model for this robot"
            )

    def embed_structures(self, structure_batch: TreeBatch) -> tuple[Tensor, Tensor | None]:
        """(embeddings (U, D_s), node states (N_u, H) or None for the MLP baseline)."""
        if self.tree:
            return self.structure_encoder.encode(structure_batch)
        return self.structure_encoder(structure_batch), None

    def forward_kinematics(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Tensor, Tensor]:
        """Predicted EE (positions (E, 3), rotations (E, 3, 3)) of ``pose_batch``.

        ``z_structure`` (B, D_s) per pose tree; ``node_map`` (N,) the row of each pose node
        in the structure batch's nodes (its node states ``structure_nodes``).
        """
        ee = pose_batch.flat.ee
        if not self.tree:
            return self._mlp_forward_kinematics(z_structure, pose_batch)
        frames, _, _ = self.node_frames(z_structure, structure_nodes, node_map, pose_batch)
        return frames.position[ee], frames.rotation[ee]

    def _mlp_forward_kinematics(
        self, z_structure: Tensor, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor]:
        """The MLP baseline's EE poses: one slot per EE from both embeddings."""
        self._check_slots(pose_batch)
        z_pose = self.pose_encoder(pose_batch)
        slots = self.fk_head(torch.cat([z_structure, z_pose], -1)).view(-1, self.max_ee, 9)
        out = slots[pose_batch.flat.ee_graph, pose_batch.flat.ee_rank]
        return out[:, 6:], rotation_from_6d(out[:, :6] + out.new_tensor(_IDENTITY6))

    def node_frames(
        self,
        z_structure: Tensor,
        structure_nodes: Tensor | None,
        node_map: Tensor,
        pose_batch: TreeBatch,
    ) -> tuple[Frames, Tensor, Tensor]:
        """The tree model's predicted frame of every node of ``pose_batch`` (arguments as
        :meth:`forward_kinematics`): learned joint transforms composed along the tree; with
        those transforms (each node in its parent's frame: rotation (N, 3, 3), translation
        (N, 3))."""
        assert structure_nodes is not None
        flat = pose_batch.flat
        states = torch.cat([structure_nodes[node_map], z_structure[flat.graph]], -1)
        rotation, translation = joint_transforms(self.fk_head(states), pose_batch.x)
        frames = batch_first(*compose(rotation.permute(1, 2, 0), translation.T, flat.layout))
        return frames, rotation, translation

    def inverse_kinematics(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor | None]:
        """Predicted pose features (H, N, F_p) of every hypothesis that put the EEs of
        ``pose_batch`` on their targets (the pose batch gives the trees; its own features
        are not read), and their scores (B, H) (None for a one-shot model, H = 1)."""
        features, _, scores = self._inverse(z_structure, targets, pose_batch)
        return features, scores

    def _inverse(
        self, z_structure: Tensor, targets: EETargets, pose_batch: TreeBatch
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """(pose features (H, N, F_p), the pose embedding they decode from (B, D_p), the
        hypotheses' scores (B, H) or None)."""
        self._check_slots(pose_batch)
        flat = pose_batch.flat
        structure_x = spatial_structure_features(flat, z_structure.dtype)
        if self.tree:
            laid = structure_x.new_zeros((pose_batch.flat.num_nodes, TARGET_FEATURES))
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
        slots = structure_x.new_zeros((pose_batch.flat.num_graphs, self.max_ee, TARGET_FEATURES))
        slots[flat.ee_graph, pose_batch.flat.ee_rank] = targets.features().to(slots.dtype)
        z_target = self.target_encoder(slots.flatten(1))
        z_pose = self.ik_head(torch.cat([z_structure, z_target], -1))
        return self.pose_decoder(z_pose, pose_batch)[None], z_pose, None

    # ------------------------------------------------------------------ predictions
    def predict(
        self,
        structure_batch: TreeBatch,
        inverse: Tensor,
        pose_batch: TreeBatch,
        targets: EETargets,
    ) -> Predictions:
        """Everything :func:`spatial_objective` scores, for the pose trees ``pose_batch``
        (``inverse`` (B,): each one's tree in ``structure_batch``) and their EE
        ``targets``."""
        z_unique, nodes = self.embed_structures(structure_batch)
        z_structure = z_unique[inverse]
        flat = pose_batch.flat
        links = None
        if self.tree:
            node_map = pose_batch.rows_in(structure_batch, inverse)
            frames, rotation, translation = self.node_frames(
                z_structure, nodes, node_map, pose_batch
            )
            fk_position, fk_rotation = frames.position[flat.ee], frames.rotation[flat.ee]
            links = (frames, rotation, translation)
        else:
            fk_position, fk_rotation = self._mlp_forward_kinematics(z_structure, pose_batch)
        features, z_predicted, scores = self._inverse(z_structure, targets, pose_batch)
        return Predictions(
            fk_position,
            fk_rotation,
            links,
            features,
            scores,
            z_predicted,
            self.pose_encoder(pose_batch),
        )

    def forward(
        self,
        structure_batch: TreeBatch,
        inverse: Tensor,
        pose_batch: TreeBatch,
        true_positions: Tensor,
        targets: EETargets,
    ) -> tuple[Tensor, dict[str, float]]:
        """``(loss, metrics)`` like every objective: :func:`spatial_objective` of
        :meth:`predict`. ``true_positions`` (N,) are the node positions of the true poses."""
        predictions = self.predict(structure_batch, inverse, pose_batch, targets)
        return spatial_objective(
            predictions, pose_batch, true_positions, targets, self.weights, self.ik_loss
        )


@dataclass
class Predictions:
    """What the spatial model predicts for a batch of poses and their EE targets.

    Shapes: fk_position (E, 3) and fk_rotation (E, 3, 3) of every EE; links (tree model;
    ``None`` for the MLP baseline): every node's predicted frame, and its transform in its
    parent's frame (rotation (N, 3, 3), translation (N, 3)); ik_features (H, N, F_p) of
    every IK hypothesis and their scores (B, H) (``None`` for one); z_ik (B, D_p) the pose
    embedding IK decodes from and z_pose (B, D_p) the pose encoder's of the true pose.
    """

    fk_position: Tensor
    fk_rotation: Tensor
    links: tuple[Frames, Tensor, Tensor] | None
    ik_features: Tensor
    scores: Tensor | None
    z_ik: Tensor
    z_pose: Tensor


def spatial_objective(
    predictions: Predictions,
    pose_batch: TreeBatch,
    true_positions: Tensor,
    targets: EETargets,
    weights: tuple[float, float],
    ik_loss: str,
) -> tuple[Tensor, dict[str, float]]:
    """The spatial multi-task loss and its metrics: w_FK · FK + w_IK · (IK + a pull of IK's
    pose embedding toward the true pose's).

    FK: the tree model's every link, in the base frame and in its parent's (each joint's
    transform gets its own signal, whatever the joints before it predict; exact FK of the
    true pose gives both), or the MLP baseline's EE poses. IK: on the joint positions of
    the hypothesis nearest the true pose (relaxed winner-take-all over H > 1, with a
    cross-entropy teaching the scores which one won), on the EE poses it reaches by exact
    FK, or both (``ik_loss``); the EE terms are metrics otherwise.
    """
    p, flat = predictions, pose_batch.flat
    joints = flat.joint_column >= 0
    fk_pos = (p.fk_position - targets.position).abs().mean()
    fk_rot = (columns6(p.fk_rotation) - columns6(targets.rotation)).abs().mean()
    if p.links is not None:
        frames, rotation, translation = p.links
        with torch.no_grad():
            q = torch.where(joints, true_positions, torch.zeros_like(true_positions))
            exact = flat_forward_kinematics(flat, q.to(frames.position.dtype))
            local_r, local_t = relative_frames(exact, flat.parent)
        fk_loss = _pose_mae(frames.position, frames.rotation, exact.position, exact.rotation)
        fk_loss = fk_loss + _pose_mae(translation, rotation, local_t, local_r)
    else:
        fk_loss = fk_pos + fk_rot
    # IK predicts the pose embedding that the pose encoder gives the true pose (the
    # paper's IK in embedding space); the MLP baseline's pose encoder trains on it too,
    # the tree model's stays as pretrained (frozen).
    latent = (p.z_ik - p.z_pose).abs().mean()
    hypotheses = features_to_angles(p.ik_features, "pose_spatial", pose_batch)  # (H, N)
    difference = torch.where(
        flat.rotates, wrap_angle(hypotheses - true_positions), hypotheses - true_positions
    ).abs()
    winner = _winners(difference, pose_batch, joints)
    nodes = torch.arange(flat.graph.numel(), device=winner.device)
    predicted = hypotheses[winner[flat.graph], nodes]
    ik_angles = difference[winner[flat.graph], nodes][joints].mean()
    angles = ik_angles
    if p.scores is not None:  # the relaxed winner-take-all, and which one won
        angles = (1.0 - RELAXATION) * ik_angles + RELAXATION * difference[:, joints].mean()
    with torch.set_grad_enabled(torch.is_grad_enabled() and ik_loss != "angles"):
        q = torch.where(joints, predicted, torch.zeros_like(predicted))
        reached = flat_forward_kinematics(flat, q)
        ik_ee = (reached.position[flat.ee] - targets.position).abs().mean()
        miss = (columns6(reached.rotation[flat.ee]) - columns6(targets.rotation)).abs().mean(-1)
        weight = targets.has_rotation.to(miss.dtype)
        ik_rot = (miss * weight).sum() / weight.sum().clamp(min=1)
    ik = {"angles": angles, "ee": ik_ee + ik_rot, "both": angles + ik_ee + ik_rot}[ik_loss]
    if p.scores is not None:
        ik = ik + SCORE_WEIGHT * nn.functional.cross_entropy(p.scores, winner)
    w_fk, w_ik = weights
    loss = w_fk * fk_loss + w_ik * (ik + LATENT_WEIGHT * latent)
    return loss, {
        "loss": loss.item(),
        "fk_mae_m": fk_pos.item(),
        "fk_rotation_mae": fk_rot.item(),
        "ik_angle_mae_rad": ik_angles.item(),
        "ik_ee_mae_m": ik_ee.item(),
        "ik_latent_mae": latent.item(),
    }
