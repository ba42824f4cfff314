"""Batching: many trees of mixed shapes as one flat graph (`TreeBatch`)."""

from robot_embed.batching.tree_batch import FEATURES, StructureTable, TreeBatch

__all__ = ["FEATURES", "StructureTable", "TreeBatch"]
