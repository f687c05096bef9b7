"""cuspidal: cusp points and nonsingular assembly-mode changes of 3-DOF planar parallel manipulators.

The second system of the journal issue (Hernandez, Altuzarra, Petuya, Macho, "Defining conditions
for nonsingular transitions between assembly modes", IEEE T-RO 25(6), 2009). Only that paper's
abstract survives; the kinematics here is a reconstruction from it and from the public cusp
literature (Zein, Wenger, Chablat; Moroz, Chablat, Wenger, Rouillier).

Layout follows the analysis: ``design`` (designs as data) → ``kinematics`` (IKP, constraints,
Jacobians) → ``dkp`` (symbolic elimination to one univariate polynomial) → ``section`` (one constant
input: the defining conditions of cusp points, all cusps of a section) → ``joint_space`` (range of
existence, cusp curves) → ``transition`` (continuation around a cusp) → ``plots``/``animate`` → ``cli``.
"""

__version__ = "0.1.0"

from .design import Design, DesignError, builtin_designs, load_design  # noqa: E402,F401
