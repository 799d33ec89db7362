"""LoopScope engine: pure numerics for finding sticky control valves.

Numpy arrays and small frozen dataclasses in, results out; no web, database or
file-format code (``tests/test_architecture.py`` guards it).

Loop data
---------
Loop                 -- one control loop's data on a uniform time grid
assess_quality       -- data-quality warnings (gaps, saturation, quantization, compression)
EngineError, InputError, InsufficientData -- the errors (InputError is a ValueError)

Valve models (thesis chapter 3)
-------------------------------
ValveModel           -- base: op (%) in, valve position (%) out, clipped to [0, 100]
Linear               -- valve without friction
Stenman              -- one-parameter stick band d (thesis eq. 3.3)
Choudhury            -- S, J flowchart model (Choudhury et al. 2005, thesis 3.4.2)
Kano                 -- S, J model with stp / u_S / d states (Kano et al. 2004, thesis 3.4.3)
TwoLayerBinaryTree   -- fS, fD two-layer binary tree model (He & Wang, thesis 3.4.4)
Karnopp              -- physical force balance (thesis eq. 3.1, 3.2, Table 3.1)
model_from_name      -- a stiction model from (S, J) in % of span
valve_init, valve_step -- compiled scalar kernels for closed loops
run_bench            -- the five ISA bench tests (thesis 3.5) on a valve model

Closed-loop simulation
----------------------
DiscreteProcess      -- G(z) with dead time
fopdt, integrating, thesis_process -- common processes (thesis eq. 4.6)
PI                   -- velocity-form PI(D) with anti-windup and output limits
Sinusoid, Step, FilteredNoise -- additive load disturbances
simulate_loop        -- PI + compensator + valve + characteristic + process, seeded
simulate_batch       -- k parameter rows in one compiled call

Detection and quantification (thesis chapter 4)
-----------------------------------------------
detect_oscillation   -- ACF zero-crossing oscillation test and period (Thornhill et al. 2003)
bicoherence_test     -- bias-corrected NGI / NLI nonlinearity test (Choudhury et al. 2004)
yamashita            -- qualitative-shape indices rho1, rho2, rho3 (Yamashita 2006)
quantify             -- ellipse fit and c-means clustering on PV-OP (thesis 4.5)
fit_ellipse          -- direct least-squares ellipse fit (Fitzgibbon 1999, Halir-Flusser)
horch_xcorr          -- OP-PV cross-correlation test (Horch 1999)
area_ratio           -- area-ratio test (Singhal & Salsbury 2005)
curve_fit_index      -- relay / triangle / sine fit index (Rossi & Scali 2005)
find_stickslip       -- stuck-then-slip episodes and their OP travel
diagnose             -- the one composition: verdict, cause, S, J, model check, advice

Model check and identification
------------------------------
identify_hammerstein -- Choudhury valve + FOPDT/ARX by separable least squares (Jelali 2008)
check_model          -- baseline, the seven causes as extensions, held-out gain (CONTRACT 4)
make_split, Split    -- the one fit / validation / test split of a record (CONTRACT 4)

Compensation (thesis chapter 5)
-------------------------------
BacklashInverse      -- approximated stiction inverse (thesis eq. 5.1)
Knocker              -- Hagglund's knocker pulses (Hagglund 2002)
AdaptiveInverse      -- NLMS / RLS adaptive inverse (thesis 5.4)
identify_controller  -- PI tuning from data by least squares on the velocity form
stability_check      -- mismatch analysis of the inverse (thesis 5.6)
advise               -- suggested settings and predicted effect of every compensator
LoopModel            -- the loop model advise simulated (stored with the report for what-if)
whatif               -- a loop model's series without and with one compensator
"""

import importlib as _importlib
import sys as _sys
import types as _pytypes
from collections.abc import Callable as _Callable
from typing import Any as _Any

#: What the catalogue hands out: a function or a class of the engine.
_Exported = _Callable[..., _Any] | type

# Lazy re-exports (PEP 562): ``import engine.types`` from the readers must not pay
# for numba and scipy; a name is imported from its module on first use.
_WHERE = {
    "run_bench": "bench_tests",
    "bicoherence_test": "bicoherence",
    "AdaptiveInverse": "compensators", "BacklashInverse": "compensators", "Knocker": "compensators",
    "advise": "advise", "identify_controller": "advise", "LoopModel": "advise",
    "stability_check": "advise", "whatif": "advise",
    "diagnose": "diagnose",
    "area_ratio": "discriminators", "curve_fit_index": "discriminators",
    "horch_xcorr": "discriminators",
    "EngineError": "errors", "InputError": "errors", "InsufficientData": "errors",
    "identify_hammerstein": "identify",
    "check_model": "model_check",
    "Split": "split", "make_split": "split",
    "detect_oscillation": "oscillation",
    "assess_quality": "quality",
    "fit_ellipse": "quantify", "quantify": "quantify",
    "PI": "simulate", "DiscreteProcess": "simulate", "FilteredNoise": "simulate",
    "Sinusoid": "simulate", "Step": "simulate", "fopdt": "simulate", "integrating": "simulate",
    "simulate_batch": "simulate", "simulate_loop": "simulate", "thesis_process": "simulate",
    "find_stickslip": "stickslip",
    "Loop": "types",
    "Choudhury": "valves", "Kano": "valves", "Karnopp": "valves", "Linear": "valves",
    "Stenman": "valves", "TwoLayerBinaryTree": "valves", "ValveModel": "valves",
    "model_from_name": "valves", "valve_init": "valves", "valve_step": "valves",
    "yamashita": "yamashita",
}


def _entry(name: str) -> property:
    """A catalogue name that is also its module's name, as a data descriptor.

    Importing ``engine.diagnose`` (the module) binds the submodule on the
    package through this setter, which keeps the name meaning the function;
    reading it imports the function from its module.
    """

    def read(self: _pytypes.ModuleType) -> _Exported:
        return _exported(name)

    def bind(self: _pytypes.ModuleType, module: _pytypes.ModuleType) -> None:
        """The import system binding the submodule of the same name: ignored."""

    return property(read, bind, doc=f"engine.{_WHERE[name]}.{name}")


class _Catalogue(_pytypes.ModuleType):
    """The package module: a catalogue name always means the function or class.

    ``advise``, ``diagnose``, ``quantify`` and ``yamashita`` are also module
    names; loading such a submodule would otherwise rebind ``engine.diagnose``
    to the module.
    """

    advise = _entry("advise")
    diagnose = _entry("diagnose")
    quantify = _entry("quantify")
    yamashita = _entry("yamashita")


_sys.modules[__name__].__class__ = _Catalogue


def _exported(name: str) -> _Exported:
    value: _Exported = getattr(_importlib.import_module(f"engine.{_WHERE[name]}"), name)
    return value


def __getattr__(name: str) -> _Exported:
    if name not in _WHERE:
        raise AttributeError(f"module 'engine' has no attribute {name!r}")
    value = _exported(name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))


__all__ = [
    # loop data
    "Loop", "assess_quality", "EngineError", "InputError", "InsufficientData",
    # valve models
    "ValveModel", "Linear", "Stenman", "Choudhury", "Kano", "TwoLayerBinaryTree", "Karnopp",
    "model_from_name", "valve_init", "valve_step", "run_bench",
    # simulation
    "DiscreteProcess", "fopdt", "integrating", "thesis_process", "PI", "Sinusoid", "Step",
    "FilteredNoise", "simulate_loop", "simulate_batch",
    # detection and quantification
    "detect_oscillation", "bicoherence_test", "yamashita", "quantify", "fit_ellipse",
    "horch_xcorr", "area_ratio", "curve_fit_index", "find_stickslip", "diagnose",
    # model check
    "identify_hammerstein", "check_model", "Split", "make_split",
    # compensation
    "BacklashInverse", "Knocker", "AdaptiveInverse", "identify_controller", "stability_check",
    "advise", "LoopModel", "whatif",
]
