"""Designs as data: shipped designs load, bad files are refused with the field named."""

import numpy as np
import pytest
import yaml

from cuspidal.design import DesignError, builtin_designs, design_from_dict, load_design


def _base():
    return yaml.safe_load(builtin_designs()["rpr2prr-d1"].read_text())


def test_shipped_designs_load():
    names = set(builtin_designs())
    assert {"ipc-3rpr", "rpr2prr-d1", "rpr2prr-family"} <= names
    ipc = load_design("ipc-3rpr")
    assert ipc.kinds == ("RPR", "RPR", "RPR")
    np.testing.assert_allclose(np.linalg.norm(ipc.b[1] - ipc.b[0]), 17.04)
    np.testing.assert_allclose(np.linalg.norm(ipc.b[2] - ipc.b[1]), 16.54, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(ipc.b[0] - ipc.b[2]), 20.84, atol=1e-4)
    d1 = load_design("rpr2prr-d1")
    assert d1.kinds == ("RPR", "PRR", "PRR")
    np.testing.assert_allclose(d1.link[1:], 1.5)


def test_family_member_equals_d1():
    fam = load_design("rpr2prr-family")
    d1 = load_design("rpr2prr-d1")
    m = load_design("rpr2prr-family@1.5")
    for attr in ("base", "u", "link", "b"):
        np.testing.assert_allclose(getattr(m, attr), getattr(d1, attr))
    np.testing.assert_allclose(fam.with_parameter(2.0).link[1:], 2.0)
    with pytest.raises(DesignError, match="outside the family range"):
        fam.with_parameter(10.0)
    with pytest.raises(DesignError, match="not a family"):
        load_design("rpr2prr-d1@2")


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d.update(colour="red"), "colour: unknown key"),
        (lambda d: d["legs"][1].update(lenght=2.0), "legs.1.lenght: unknown key"),
        (lambda d: d["legs"][1].update(type="RPP"), "legs.1.type"),
        (lambda d: d["legs"][1].update(link=-1.0), "legs.1.link"),
        (lambda d: d["legs"][2].update(direction=[0, 0]), "legs.2.direction"),
        (lambda d: d["legs"][0].update(pivot=["a", 0]), "legs.0.pivot"),
        (lambda d: d.update(platform=[[0, 0], [1, 0], [0, 0]]), "platform points coincide"),
        (lambda d: d.update(rho1_range=[3, 1]), "rho1_range"),
        (lambda d: d.pop("legs"), "legs"),
    ],
)
def test_bad_designs_name_the_field(edit, field):
    data = _base()
    edit(data)
    with pytest.raises(DesignError) as err:
        design_from_dict(data, "test.yaml")
    assert field in str(err.value)


def test_unknown_name_and_not_a_design(tmp_path):
    with pytest.raises(DesignError, match="no design"):
        load_design("no-such-design")
    p = tmp_path / "x.yaml"
    p.write_text("- just\n- a list\n")
    with pytest.raises(DesignError, match="mapping"):
        load_design(str(p))
    p.write_text("name: [unclosed\n")
    with pytest.raises(DesignError, match="not valid YAML"):
        load_design(str(p))


def test_family_expression_names_checked():
    data = yaml.safe_load(builtin_designs()["rpr2prr-family"].read_text())
    data["legs"][1]["link"] = "2 * lnk"
    with pytest.raises(DesignError, match="legs.1.link: unknown name"):
        design_from_dict(data)
    data["legs"][1]["link"] = "2 * link"
    d = design_from_dict(data)
    assert d.link[1] == pytest.approx(3.0)


@pytest.mark.parametrize("payload", [
    "exec('open(\"PWNED\", \"w\").write(\"x\")') or 0",
    "__import__('os').system('touch PWNED')",
    "Symbol('x').__class__.__mro__",
    "(lambda: 0)()",
    "[1][0]",
    "open('PWNED', 'w')",
])
def test_design_file_never_runs_code(tmp_path, monkeypatch, payload):
    """Numbers in a design file go through a restricted grammar, not sympify/eval."""
    monkeypatch.chdir(tmp_path)
    data = _base()
    data["legs"][0]["pivot"] = [payload, 0]
    path = tmp_path / "evil.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(DesignError, match=r"legs\.0\.pivot"):
        load_design(str(path))
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("value, why", [
    (float("nan"), "finite number"), (float("inf"), "finite number"), (True, "finite number"),
    ("9**9**9", "exponent"), ("1e300", "larger than"), ("10**6*10**6*10**6", "larger than"),
    ("sqrt(-1)", "finite real"), ("1/0", "division by zero"), ("x + 1", "unknown name"),
])
def test_design_numbers_bounded(tmp_path, value, why):
    data = _base()
    data["platform"][1][0] = value
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(DesignError, match=why):
        load_design(str(path))


def test_design_expressions_exact():
    data = _base()
    data["platform"][1] = ["-2/2", "sqrt(1/4)"]
    d = design_from_dict(data)
    import sympy as sp
    assert d.sym["b"][1] == [sp.Integer(-1), sp.Rational(1, 2)]
    np.testing.assert_allclose(d.b[1], [-1.0, 0.5])
