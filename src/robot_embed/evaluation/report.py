"""The reproduce report: ``report.json`` (every number), ``report.md`` and ``report.html``.

Both documents are rendered from one list of blocks, so they always say the same thing;
the figures are PNG files beside them.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robot_embed.io import atomic_write_bytes, atomic_write_json

Block = tuple[Any, ...]
#: The metrics the planar report quotes: the EE's FK error and the one-shot IK's.
FK, IK = "fk_position_mm", "ik_decoder_position_mm"


def _mm(metrics: dict, key: str, stat: str = "median") -> str:
    if "not_applicable" in metrics:
        return "n/a"
    return f"{metrics[key]['overall'][stat]:.1f}"


def _f(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _error_table(evaluation: dict) -> Block:
    rows = []
    for name, entry in evaluation.items():
        for where, label in (
            ("seen_robots", "seen robots, test poses"),
            ("heldout_robots", "held-out robots"),
            ("unseen_joint_counts", "unseen joint counts (5, 6)"),
        ):
            m = entry[where]
            rows.append(
                [
                    name,
                    label,
                    _mm(m, FK),
                    _mm(m, FK, "p90"),
                    _mm(m, IK),
                    _mm(m, IK, "p90"),
                    "n/a"
                    if "not_applicable" in m
                    else _f(m["ik_decoder_joint_error"]["overall"]["mean"]),
                ]
            )
    headers = [
        "model",
        "robots",
        "FK median (mm)",
        "FK p90 (mm)",
        "IK median (mm)",
        "IK p90 (mm)",
        "IK angle MAE (rad)",
    ]
    return ("table", headers, rows)


def _joint_table(evaluation: dict) -> Block:
    rows = []
    for name, entry in evaluation.items():
        for where in ("seen_robots", "unseen_joint_counts"):
            m = entry[where]
            if "not_applicable" in m:
                continue
            for joints, fk in m[FK]["by_joints"].items():
                ik = m[IK]["by_joints"][joints]
                rows.append([name, joints, f"{fk['median']:.1f}", f"{ik['median']:.1f}"])
    return ("table", ["model", "joints", "FK median (mm)", "IK median (mm)"], rows)


def _score_table(scores: dict, prefix: str, columns: list[str]) -> Block:
    rows = []
    for key, values in scores.items():
        if key.startswith(prefix):
            rows.append([key[len(prefix) :]] + [_f(values.get(c)) for c in columns])
    return ("table", ["embedding", *columns], rows)


def _readings(report: dict) -> dict[str, str]:
    """One-line readings of each figure, from the numbers."""
    ev, sc = report["evaluation"], report["embeddings"]
    tree, mlp = ev["train-tree"]["seen_robots"], ev["train-mlp"]["seen_robots"]
    large = ev["train-tree-large"]
    s_tree, s_mlp = sc["structure/train-tree"], sc["structure/train-mlp"]
    p_tree, p_mlp = sc["pose/train-tree"], sc["pose/train-mlp"]
    ed, fb = sc["structure/pretrain-tree-ed"], sc["structure/pretrain-tree-fb"]
    ablation = {k.split("/", 1)[1]: v for k, v in sc.items() if k.startswith("ablation/")}
    best = max(ablation, key=lambda k: ablation[k]["knn_accuracy_joints"])
    return {
        "curves": (
            f"Paper config after training: FK median {_mm(tree, FK)} mm (tree) vs "
            f"{_mm(mlp, FK)} mm (MLP); IK median {_mm(tree, IK)} mm vs "
            f"{_mm(mlp, IK)} mm; the larger tree reaches FK "
            f"{_mm(large['seen_robots'], FK)} mm and IK "
            f"{_mm(large['seen_robots'], IK)} mm."
        ),
        "tsne": (
            "Joint count from the structure embedding by 5-NN: "
            f"{s_tree['knn_accuracy_joints']:.2f} (tree) vs "
            f"{s_mlp['knn_accuracy_joints']:.2f} (MLP); first-link R² "
            f"{s_tree['r2_first_link_length']:.2f} vs {s_mlp['r2_first_link_length']:.2f}; pose "
            f"embeddings give the first angle with R² {p_tree['r2_first_angle_sincos']:.2f} vs "
            f"{p_mlp['r2_first_angle_sincos']:.2f}."
        ),
        "poses": "Arms drawn from the two ends of the tree pose-embedding cluster's long axis.",
        "edfb": (
            f"Structure embeddings, ED vs FB: joint-count kNN {ed['knn_accuracy_joints']:.2f} vs "
            f"{fb['knn_accuracy_joints']:.2f}, first-link R² {ed['r2_first_link_length']:.2f} vs "
            f"{fb['r2_first_link_length']:.2f}."
        ),
        "ablation": (
            "Joint-count kNN by schedule: "
            + ", ".join(f"{k} {v['knn_accuracy_joints']:.2f}" for k, v in ablation.items())
            + f"; best: {best}."
        ),
    }


def blocks(report: dict) -> list[Block]:
    read = _readings(report)
    dataset = report["dataset"]
    structure_cols = [
        "knn_accuracy_joints",
        "r2_first_link_length",
        "r2_total_reach",
        "tsne_trustworthiness",
        "spread",
    ]
    pose_cols = ["r2_first_angle_sincos", "r2_ee_position", "tsne_trustworthiness", "spread"]
    wall = report["wall_seconds"]
    return [
        ("h1", f"robot-embed reproduce report ({report['preset']} preset)"),
        (
            "p",
            f"Seed {report['seed']}; {dataset['n_structures']:,} robots, "
            f"{dataset['n_poses']:,} poses; total wall time {sum(wall.values()) / 60:.1f} min.",
        ),
        ("h2", "Data"),
        (
            "img",
            "data_distribution.png",
            "First vs second node feature by joint count (paper Fig. 5).",
        ),
        ("h2", "Learning curves"),
        ("img", "learning_curves.png", read["curves"]),
        ("h2", "Forward and inverse kinematics errors"),
        (
            "p",
            "FK: |predicted EE − true EE|. IK: |FK(predicted angles) − target| with the exact FK.",
        ),
        _error_table(report["evaluation"]),
        ("h3", "Per joint count"),
        _joint_table(report["evaluation"]),
        ("h2", "Embeddings"),
        ("img", "tsne_embeddings.png", read["tsne"]),
        ("h3", "Structure embeddings"),
        _score_table(report["embeddings"], "structure/", structure_cols),
        ("h3", "Pose embeddings"),
        _score_table(report["embeddings"], "pose/", pose_cols),
        ("h2", "Sampled poses"),
        ("img", "sampled_poses.png", read["poses"]),
        ("h2", "ED vs FB"),
        ("img", "ed_vs_fb.png", read["edfb"]),
        ("h2", "Message-passing ablation"),
        ("img", "ablation.png", read["ablation"]),
        _score_table(report["embeddings"], "ablation/", structure_cols),
        ("h2", "Wall time per stage"),
        ("table", ["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in wall.items()]),
        ("h2", "Versions"),
        ("table", ["package", "version"], [[k, v] for k, v in report["versions"].items()]),
        ("p", "Every run's full configuration is in report.json under `runs`."),
    ]


def to_markdown(items: list[Block]) -> str:
    lines: list[str] = []
    for item in items:
        kind = item[0]
        if kind in {"h1", "h2", "h3"}:
            lines += ["#" * int(kind[1]) + " " + item[1], ""]
        elif kind == "p":
            lines += [item[1], ""]
        elif kind == "img":
            lines += [f"![{item[1]}]({item[1]})", "", f"*{item[2]}*", ""]
        elif kind == "table":
            headers, rows = item[1], item[2]
            lines.append("| " + " | ".join(headers) + " |")
            lines.append("|" + "---|" * len(headers))
            lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
            lines.append("")
    return "\n".join(lines)


def to_html(items: list[Block]) -> str:
    body: list[str] = []
    for item in items:
        kind = item[0]
        if kind in {"h1", "h2", "h3"}:
            body.append(f"<{kind}>{html.escape(item[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{html.escape(item[1])}</p>")
        elif kind == "img":
            body.append(
                f'<figure><img src="{html.escape(item[1])}" alt="{html.escape(item[1])}">'
                f"<figcaption>{html.escape(item[2])}</figcaption></figure>"
            )
        elif kind == "table":
            head = "".join(f"<th>{html.escape(h)}</th>" for h in item[1])
            rows = "".join(
                "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                for row in item[2]
            )
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "img{max-width:100%}table{border-collapse:collapse;margin:1em 0}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
        "figcaption{font-style:italic}"
    )
    return (
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>robot-embed report</title>"
        f"<style>{style}</style></head><body>{''.join(body)}</body></html>\n"
    )


def write_report(
    out: Path, report: dict, build: Callable[[dict], list[Block]] | None = None
) -> None:
    """``report.json``, and the Markdown and HTML of the blocks ``build`` makes of it (the
    paper pipeline's by default)."""
    atomic_write_json(out / "report.json", report)
    items = (build or blocks)(report)
    atomic_write_bytes(out / "report.md", to_markdown(items).encode())
    atomic_write_bytes(out / "report.html", to_html(items).encode())
