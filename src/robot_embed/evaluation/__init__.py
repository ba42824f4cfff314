"""Metrics, embeddings, figures and reports."""
