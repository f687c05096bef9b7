"""The controller seam: registry, declared capabilities, refusals, and one conformance table
that every registered controller passes."""

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.control import (
    CONTROLLERS,
    ControllerError,
    FormationParams,
    controller_class,
    make_controller,
)
from omniform.scenarios import ScenarioError, load_scenario

runner = CliRunner()


def base(q, d):
    return FormationParams(k=np.full((q, 2), 3.0), d=np.full(q, d),
                           s_r_des=np.tile([0.4, 2.4], (q, 1)))


def test_registry_holds_every_kind():
    assert set(CONTROLLERS) == {"paper", "sinusoid", "active", "dynamic-extension"}
    assert controller_class("active").capabilities.uses_covariance
    assert controller_class("dynamic-extension").capabilities.marker_offset == "zero"
    with pytest.raises(ControllerError, match="unknown kind 'pid'.*known: active"):
        controller_class("pid")


@pytest.mark.parametrize("kind", sorted(CONTROLLERS))
def test_conformance(kind, rng):
    """Shapes, a batch equals the loop over its items, finite commands, state round trip."""
    cls = CONTROLLERS[kind]
    d = 0.0 if cls.capabilities.marker_offset == "zero" else 0.1
    ctl = make_controller(kind, base(3, d))
    N = 4
    s = np.stack([rng.uniform(0.2, 0.8, (N, 3)), rng.uniform(-3, 3, (N, 3)),
                  rng.uniform(-0.5, 0.5, (N, 3))], -1)
    P = np.broadcast_to(np.diag([4e-4, 1e-4, 1e-4]), (N, 3, 3, 3)).copy()
    u_l = np.column_stack([np.full(N, 0.3), [0.0, 0.2, 0.0, -0.1]])
    state = ctl.initial_state(s, u_l)
    assert state.shape == (N, 3, cls.state_dim)
    u, nxt = ctl.control(state, s, P, u_l, 0.01)
    assert u.shape == (N, 3, 2) and nxt.shape == state.shape
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(nxt))
    for n in range(N):
        un, sn = ctl.control(state[n], s[n], P[n], u_l[n], 0.01)
        np.testing.assert_allclose(un, u[n], rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(sn, nxt[n], rtol=1e-13, atol=1e-15)


def test_capabilities_drive_refusals():
    with pytest.raises(ControllerError, match="d > 0.*dynamic-extension"):
        make_controller("paper", base(2, 0.0))
    with pytest.raises(ControllerError, match="axle.*controller.kind: paper"):
        make_controller("dynamic-extension", base(2, 0.1))
    with pytest.raises(ScenarioError, match="followers.d.0.*dynamic-extension"):
        load_scenario("paper-sim", ["followers.d=[0.0]"])
    with pytest.raises(ScenarioError, match="followers.d.0.*axle"):
        load_scenario("paper-sim-d0", ["followers.d=[0.1]"])
    with pytest.raises(ScenarioError, match="safety_distance.*free marker velocity"):
        load_scenario("paper-sim-d0", ["controller.safety_distance=0.2"])
    with pytest.raises(ScenarioError, match="unknown kind 'pid'"):
        load_scenario("paper-sim", ["controller.kind=pid"])


@pytest.mark.parametrize("override,words", [
    ("controller.kind=pid", ["controller.kind", "unknown kind", "known:"]),
    ("controller.active.frequency=0", ["controller.active.frequency", "greater than 0"]),
    ("controller.safety_distance=-1", ["controller.safety_distance", "greater than 0"]),
    ("controller.extension.v_min=0", ["controller.extension.v_min", "greater than 0"]),
])
def test_bad_controller_input_exits_3(override, words, tmp_path):
    r = runner.invoke(app, ["simulate", "-o", str(tmp_path / "o"), "--set", override])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    for w in words:
        assert w in r.output, (w, r.output)
    assert "Traceback" not in r.output


def test_options_defaults_have_one_source():
    sc = load_scenario("paper-sim")
    from omniform.control import ActiveOptions, ExtensionOptions, SinusoidOptions

    assert tuple(sc.controller.active.model_dump().values()) == tuple(ActiveOptions())
    assert tuple(sc.controller.sinusoid.model_dump().values()) == tuple(SinusoidOptions())
    assert tuple(sc.controller.extension.model_dump().values()) == tuple(ExtensionOptions())
