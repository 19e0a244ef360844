"""The scene's physics choices are spelled in one module (issue 10).

asph_physics reads the `&physics` strings and resolves them once into enumerations and
flags (phys%anisotropic, phys%switched, phys%pm, ...).  Anywhere else a comparison of the
strings would be a second place that decides what a choice means, so this test reads every
Fortran source and fails on one.
"""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FORTRAN = ROOT / "src" / "fortran"

# phys%hydro == 'asph', cfg%phys%gravity /= 'none', select case (s%cfg%phys%viscosity), ...
STRING_USE = re.compile(
    r"phys%(hydro|viscosity|gravity|expansion)\s*(==|/=|\.eq\.|\.ne\.)|"
    r"select\s+case\s*\(\s*[\w%]*phys%(hydro|viscosity|gravity|expansion)\s*\)",
    re.IGNORECASE)


def test_no_physics_string_compared_outside_asph_physics() -> None:
    sources = sorted(FORTRAN.rglob("*.f90"))
    assert len(sources) > 20, "the Fortran sources were not found"
    offenders = []
    for path in sources:
        if path.name == "asph_physics.f90":
            continue
        for number, line in enumerate(path.read_text().splitlines(), start=1):
            code = line.split("!", 1)[0]
            if STRING_USE.search(code):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, "physics strings compared outside asph_physics:\n" + "\n".join(offenders)


def test_the_detector_sees_a_comparison() -> None:
    # the pattern above must catch the forms it is there for (a test that cannot fail is a defect)
    assert STRING_USE.search("if (s%cfg%phys%hydro == 'asph') then")
    assert STRING_USE.search("gravity = s%cfg%phys%gravity /= 'none'")
    assert STRING_USE.search("select case (cfg%phys%viscosity)")
    assert not STRING_USE.search("if (s%cfg%phys%anisotropic) then")
