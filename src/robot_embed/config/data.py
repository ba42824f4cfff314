"""Dataset generation: everything that determines a dataset's bytes (torch-free)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

from robot_embed.config.ik import IK_BACKENDS
from robot_embed.config.robots import FAMILIES, FAMILY_DEFAULTS, LINKAGES, parse_linkages
from robot_embed.config.spec import (
    Spec,
    check_choice,
    flag_name,
    parse_int_set,
    parse_range,
    spec_field,
    validate,
)
from robot_embed.errors import InputError

#: Poses by IK from targets spread over the workspace (the paper), or uniform in joint space.
POSE_SAMPLING = ("workspace", "joint")
#: The dataset layout version this config writes (``manifest.json``'s ``schema_version``).
DATA_SCHEMA_VERSION = 5
DEFAULT_POSES = {"reacher": "workspace"}  # the paper; the spatial families: "joint"


@dataclass(frozen=True)
class GenerateConfig:
    """Everything that determines a dataset's bytes (``workers`` does not).

    Family-specific fields are ``None`` until resolved from :data:`FAMILY_DEFAULTS`;
    giving one to a family it does not apply to is an error.
    """

    family: str = spec_field("reacher", Spec("Robot family (--urdf sets urdf).", choices=FAMILIES))
    joints: tuple[int, ...] | None = spec_field(
        None,
        Spec(
            "Joint counts: a range (2-4) or a list (2,3,4) [default: reacher 2-4, arm 3-7].",
            low=1,
            high=64,
            parse=parse_int_set,
            families=("reacher", "arm", "spatial"),
        ),
    )
    chains: tuple[int, ...] | None = spec_field(
        None,
        Spec(
            "Chains (fingers, legs) per robot: a range or a list [default: 2-4].",
            low=1,
            high=8,
            parse=parse_int_set,
            families=("hand", "legged", "spatial"),
        ),
    )
    linkages: tuple[str, ...] | None = spec_field(
        None,
        Spec(
            "Closed-chain families of --family linkage, a list [default: all: "
            + ",".join(LINKAGES)
            + "].",
            parse=parse_linkages,
            families=("linkage",),
            metavar="NAMES",
        ),
    )
    robots_per_joint: int = spec_field(
        200,
        Spec(
            "Robots per joint count (per chain count for hand and legged, per linkage) "
            "[default: the --preset's].",
            low=1,
        ),
    )
    poses_per_robot: int = spec_field(
        500, Spec("Kept poses per robot [default: the --preset's].", low=1)
    )
    link_length: tuple[float, float] | None = spec_field(
        None,
        Spec(
            "Reacher link lengths are drawn from U(LOW, HIGH) metres [default: 0.1:0.4].",
            low=0,
            high=100,
            low_open=True,
            parse=parse_range,
            families=("reacher",),
        ),
    )
    joint_limit_deg: float | None = spec_field(
        None,
        Spec(
            "Reacher limit of every joint but the base (unlimited), +/- degrees [default: 170].",
            low=0,
            high=180,
            low_open=True,
            families=("reacher",),
            flag="--joint-limit",
        ),
    )
    poses: str | None = spec_field(
        None,
        Spec(
            "Poses by IK from targets spread over the workspace (the paper), or uniform in "
            "joint space (exact by construction) [default: reacher workspace, else joint].",
            choices=POSE_SAMPLING,
        ),
    )
    ik: str = spec_field(
        "native",
        Spec(
            "IK backend: batched Levenberg-Marquardt, or PyBullet as in the paper.",
            choices=IK_BACKENDS,
        ),
    )
    seed: int = spec_field(0, Spec("Seed of everything random.", low=0, high=2**31 - 1))
    test_fraction: float = spec_field(
        0.2,
        Spec(
            "Fraction of each robot's poses in the test split (the paper's 8:2).",
            low=0,
            high=1,
            high_open=True,
        ),
    )
    heldout_robot_fraction: float | None = spec_field(
        None,
        Spec(
            "Fraction of robots held out of training entirely (split_structure=test) "
            "[default: 0.1; 0 for --urdf, the user's robots are to train on].",
            low=0,
            high=1,
            high_open=True,
        ),
    )
    tolerance: float = spec_field(
        1e-6,
        Spec(
            "Keep a pose only if |FK(q) - target| is within this many metres.",
            low=0,
            high=0.01,
            low_open=True,
        ),
    )
    capsule_radius: float = spec_field(
        0.01,
        Spec(
            "Radius of the link capsules for the self-collision filter, metres (0: no filter).",
            low=0,
            high=1,
        ),
    )
    urdf: tuple[str, ...] = spec_field(
        (),
        Spec(
            "The user's own robots (URDF or MJCF files, repeatable; --urdf is the same); "
            "sets --family urdf.",
            flag="--robot",
            aliases=("--urdf",),
            metavar="FILE",
        ),
    )
    ee: tuple[str, ...] = spec_field(
        (),
        Spec(
            "End effectors of the --robot robots: links, MJCF bodies or sites [default: the "
            "leaf links].",
            metavar="LINK",
        ),
    )
    schema_version: int = field(default=DATA_SCHEMA_VERSION)

    def __post_init__(self) -> None:
        check_choice("--family", self.family, FAMILIES)
        if self.urdf and self.family != "urdf":
            object.__setattr__(self, "family", "urdf")
        if self.family == "urdf" and not self.urdf:
            raise InputError("--family urdf needs robots: pass --robot FILE (repeatable)")
        if self.ee and self.family != "urdf":
            raise InputError("--ee picks end effectors of --robot robots; pass --robot FILE")
        for f in fields(self):
            spec = f.metadata.get("spec")
            if spec is None or spec.families is None:
                continue
            value = getattr(self, f.name)
            if self.family not in spec.families:
                if value is not None:
                    flag = spec.flag or flag_name(f.name)
                    raise InputError(
                        f"{flag} applies to the {' and '.join(spec.families)} "
                        f"famil{'y' if len(spec.families) == 1 else 'ies'}, not to {self.family}"
                    )
            elif value is None:
                object.__setattr__(self, f.name, FAMILY_DEFAULTS[self.family][f.name])
        if self.poses is None:
            object.__setattr__(self, "poses", DEFAULT_POSES.get(self.family, "joint"))
        if self.heldout_robot_fraction is None:
            object.__setattr__(
                self, "heldout_robot_fraction", 0.0 if self.family == "urdf" else 0.1
            )
        for name in ("joints", "chains"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(sorted(set(value))))
        validate(self)
        if self.link_length is not None and self.link_length[0] > self.link_length[1]:
            raise InputError(
                f"expected --link-length LOW:HIGH with 0 < LOW <= HIGH (got {self.link_length})"
            )
        for name in self.linkages or ():
            check_choice("linkage", name, LINKAGES)
        if self.family == "linkage" and self.poses != "joint":
            raise InputError(
                "the linkage family draws its actuated joints uniformly (--poses joint) and "
                "assembles the rest"
            )
        if self.family == "reacher" and self.poses == "joint":
            raise InputError(
                "the reacher family samples poses by IK (--poses workspace), as the paper does"
            )

    @property
    def spatial(self) -> bool:
        """A family of spatial robots (everything but the paper's planar reacher, whose
        poses come from planar IK targets and whose runs take the paper's features)."""
        return self.family != "reacher"

    def groups(self) -> list[tuple[str, int, str]]:
        """(family, size, label) of each group of ``robots_per_joint`` robots, in order:
        joint counts of arms and reachers, chain counts of hands and legged bodies (the
        label counts them in the manifest; the spatial mix prefixes the family; none for
        robots read from URDF)."""
        joints, chains = self.joints or (), self.chains or ()
        if self.family == "spatial":
            parts = [("arm", n) for n in joints] + [
                (family, c) for family in ("hand", "legged") for c in chains
            ]
            return [(family, size, f"{family}{size}") for family, size in parts]
        if self.family == "linkage":
            return [(name, 1, name) for name in self.linkages or ()]
        sizes = joints if self.family in ("reacher", "arm") else chains
        return [(self.family, size, str(size)) for size in sizes]

    def to_json(self) -> dict:
        payload = asdict(self)
        for key, value in payload.items():
            if isinstance(value, tuple):
                payload[key] = list(value)
        return payload

    @classmethod
    def from_json(cls, payload: dict) -> GenerateConfig:
        known = {f.name for f in fields(cls)}
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in payload.items() if k in known}
        return cls(**data)
