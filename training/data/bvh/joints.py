"""Finding the pelvis and the legs of a BVH skeleton by joint name, or from an explicit mapping.

`side_and_base` splits a joint name into its side and a normalised base name (`_L`/`_R` suffixes,
`Left`/`Right` prefixes or suffixes, short `l`/`r` prefixes, namespaces such as `mixamorig:`);
`find_leg_joints` ranks the candidates of each role and keeps the first hip -> knee -> ankle -> toe that
descends the hierarchy (`ROLES` names the nine roles). When no toe joint hangs below the ankle, the
ankle's End Site is the toe point, written `"<ankle>/End Site"` (`END_SITE`). Pure functions of the
skeleton's names and parents; no arrays.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

from kinematics import BvhSkeleton

ROLES = ("pelvis", "hip_l", "knee_l", "ankle_l", "toe_l", "hip_r", "knee_r", "ankle_r", "toe_r")
END_SITE = "/End Site"


# Normalised base names (lower case, no separators) of each leg role, best first. CMU's LHipJoint sits at
# the pelvis centre, so the thigh names outrank "hip" and "hipjoint".
_LEG_BASES = {
    "hip": ("upperleg", "upleg", "thigh", "femur", "hip", "hipjoint"),
    "knee": ("lowerleg", "leg", "knee", "shin", "calf", "tibia", "loleg", "lowleg"),
    "ankle": ("foot", "ankle"),
    "toe": ("toes", "toebase", "toe", "toejoint", "ball", "toesbase", "toe0"),
}
_PELVIS_BASES = ("hips", "pelvis", "hip", "root", "jointroot", "hipsroot")
_SEP = r"[_\.\s\-:]"


def _base(text: str) -> str:
    return re.sub(r"[_\.\s\-:]", "", text).lower()


def side_and_base(name: str) -> tuple[str | None, str]:
    """Split a joint name into its side ('l', 'r' or None) and normalised base name.

    `UpperLeg_L` -> ('l', 'upperleg'); `LeftUpLeg` -> ('l', 'upleg'); `lHip` -> ('l', 'hip');
    `mixamorig:RightFoot` -> ('r', 'foot'); `R_Knee` -> ('r', 'knee'); `Hips` -> (None, 'hips').
    """
    name = name.split(":")[-1].split("|")[-1].strip()
    m = re.match(r"^(left|right)" + _SEP + r"?(.+)$", name, re.IGNORECASE)
    if m:
        return m.group(1)[0].lower(), _base(m.group(2))
    m = re.match(r"^(.+?)" + _SEP + r"?(left|right)$", name, re.IGNORECASE)
    if m:
        return m.group(2)[0].lower(), _base(m.group(1))
    m = re.match(r"^(.+?)" + _SEP + r"([LlRr])$", name)
    if m:
        return m.group(2).lower(), _base(m.group(1))
    m = re.match(r"^([LlRr])(?:" + _SEP + r"|(?=[A-Z0-9]))(.+)$", name)
    if m:
        return m.group(1).lower(), _base(m.group(2))
    return None, _base(name)


def _ancestors(parents: Sequence[int], j: int) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = parents[j]
    return out


def find_leg_joints(
    skeleton: BvhSkeleton, mapping: Mapping[str, str] | None = None, source: str = "<clip>"
) -> dict[str, str]:
    """The joints of the pelvis and of both legs: a dict over `ROLES` to joint names.

    Roles given in `mapping` are taken as they are (each must name a joint); the others are found by
    name. The chain hip -> knee -> ankle -> toe must descend the hierarchy; when no toe joint hangs below
    the ankle, the ankle's End Site is the toe point, recorded as `"<ankle>/End Site"`. The pelvis is
    `Hips`, `pelvis`, `Root` (any of these, above both hips), else the hips' lowest common ancestor.

    Raises ValueError naming `source`, the roles it could not find and the joints the file has.
    """
    names, parents = skeleton.names, skeleton.parents
    mapping = dict(mapping or {})
    unknown = [k for k in mapping if k not in ROLES]
    if unknown:
        raise ValueError(
            f"{source}: unknown joint role(s) {unknown} in the mapping; roles are {', '.join(ROLES)}"
        )
    index = {n: i for i, n in enumerate(names)}
    for role, joint in mapping.items():
        owner = joint[: -len(END_SITE)] if role.startswith("toe") and joint.endswith(END_SITE) else joint
        if owner not in index:
            raise ValueError(
                f"{source}: the mapping gives {role}={joint!r}, but the file has no such joint; "
                f"joints: {', '.join(names)}"
            )
    parsed = [side_and_base(n) for n in names]
    found: dict[str, str] = {}
    problems: list[str] = []
    for side in ("l", "r"):
        options: dict[str, list[str]] = {}
        for part, bases in _LEG_BASES.items():
            if f"{part}_{side}" in mapping:
                options[part] = [mapping[f"{part}_{side}"]]
            else:
                cands = sorted(
                    (bases.index(b), i) for i, (s, b) in enumerate(parsed) if s == side and b in bases
                )
                options[part] = [names[i] for _, i in cands]
        chain, problem = _leg_chain(options, skeleton, index)
        if chain is None:
            problems.append(problem.format(side=side))
        else:
            found.update({f"{part}_{side}": joint for part, joint in chain.items()})
    if problems:
        raise ValueError(
            f"{source}: cannot find the legs: {'; '.join(problems)}. "
            f"Conventions found by name: UpperLeg_L/LowerLeg_L/Foot_L/Toes_L, "
            f"LeftUpLeg/LeftLeg/LeftFoot/LeftToeBase, lHip/lKnee/lAnkle/lToeJoint. "
            f"The file's joints: {', '.join(names)}. Map them explicitly, e.g. "
            f"--joints 'hip_l=...,knee_l=...,ankle_l=...,toe_l=...,hip_r=...,knee_r=...,ankle_r=...,toe_r=...'"
        )
    hips = [index[found["hip_l"]], index[found["hip_r"]]]
    common = [a for a in _ancestors(parents, hips[0]) if a in _ancestors(parents, hips[1]) and a not in hips]
    if "pelvis" in mapping:
        found["pelvis"] = mapping["pelvis"]
    else:
        cands = sorted(
            (_PELVIS_BASES.index(b), i) for i, (s, b) in enumerate(parsed) if s is None and b in _PELVIS_BASES
        )
        above = [i for _, i in cands if i in common]
        if above:
            found["pelvis"] = names[above[0]]
        elif common:
            found["pelvis"] = names[common[0]]  # the hips' lowest common ancestor
        else:
            raise ValueError(f"{source}: the two hip joints have no common ancestor to serve as the pelvis")
    return {role: found[role] for role in ROLES}


def _leg_chain(
    options: dict[str, list[str]], skeleton: BvhSkeleton, index: dict[str, int]
) -> tuple[dict[str, str] | None, str]:
    """The best-ranked hip, knee, ankle, toe that descend one another, or None and what went wrong."""
    parents = skeleton.parents

    def below(child: str, parent: str) -> bool:
        return index[parent] in _ancestors(parents, index[child])[1:]

    empty = [part for part in ("hip", "knee", "ankle") if not options[part]]
    if empty:
        return None, "no " + ", ".join(f"{p}_{{side}}" for p in empty) + " joint"
    for hip in options["hip"]:
        for knee in (k for k in options["knee"] if below(k, hip)):
            for ankle in (a for a in options["ankle"] if below(a, knee)):
                toes = [t for t in options["toe"] if t.endswith(END_SITE) or below(t, ankle)]
                if toes:
                    return {"hip": hip, "knee": knee, "ankle": ankle, "toe": toes[0]}, ""
                if index[ankle] in skeleton.end_site_parents:
                    return {"hip": hip, "knee": knee, "ankle": ankle, "toe": ankle + END_SITE}, ""
                return None, f"no toe_{{side}} joint or End Site below {ankle!r}"
    return None, (
        f"the {{side}} leg's candidates (hip {options['hip']}, knee {options['knee']}, ankle {options['ankle']}) "
        "do not form a chain in the hierarchy"
    )
