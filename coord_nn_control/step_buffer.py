"""The compiled control step's constants and results, each in one float array.

:func:`coord_nn_control.kernels.control_step` takes the controller's constants packed once
(:func:`pack_constants`: the kinematics, the networks' coefficients, the guard and the gains,
with a header of sizes, switches and offsets) and writes all it computes into one result
array per step (:class:`Layout`): the output vectors, the arm forces, D^, C^, the
activations, the measured joints and pose and G^_M a later hold keeps, a copy of the limited torque
(the rate limit's memory) and the new weights. Few array arguments make the call cheap (numba
types and unboxes each argument).

The objects a step returns (:class:`~coord_nn_control.controller.ControlOutput` with its
Reference, Estimate and SafetyReport, the new Weights, the HoldTarget) are subclasses whose
fields are views of the result array made at their first read (:class:`Lazy`), so a caller
that reads only the torque pays for no other view. The fields' values are those of the eager
objects; the result array of a step is never written again, so every view stays valid.
"""
from __future__ import annotations

import math

import numpy as np

from coord_nn_control import kernels
from coord_nn_control.estimators import Estimate, Weights
from coord_nn_control.hold import HoldTarget
from coord_nn_control.safety import SafetyReport
from coord_nn_control.trajectory import Reference

#: Header of the constants (integers as floats): m, n, nodes of D, C, G activations (0 for G
#: when shared), nodes of the G weights, shared_xi, joint_inputs, ref_arm, paper_law, update,
#: then the offsets of the result array's sections (:data:`SECTIONS`) and its size.
HEADER = ("m", "n", "N_D", "N_C", "N_Gxi", "N_Gw", "shared_xi", "joint_inputs", "ref_arm",
          "paper_law", "update")
#: The result array's sections in order.
SECTIONS = ("vectors", "arms", "DC", "xi_D", "xi_C", "xi_G", "q", "x", "G", "tau_prev",
            "W_D", "W_C", "W_G")


class Layout:
    """The result array of one step for ``m`` arms, ``n`` coordinates and the node counts
    (``N_Gxi`` 0 when G shares D's activations): the shape and offset of each section of
    :data:`SECTIONS` (``vectors`` (10, n) as :class:`kernels.StepOutput`, ``arms`` (4, m, n),
    ``DC`` (2, n, n), the activations, ``q`` (m, n) and ``x`` (n,) measured and ``G`` (n,)
    for the hold target (copies, apart from the output), ``tau_prev`` (m, n), the new
    weights)."""

    def __init__(self, m: int, n: int, N_D: int, N_C: int, N_Gxi: int, N_Gw: int):
        shapes = {"vectors": (10, n), "arms": (4, m, n), "DC": (2, n, n), "xi_D": (N_D,),
                  "xi_C": (N_C,), "xi_G": (N_Gxi,), "q": (m, n), "x": (n,), "G": (n,),
                  "tau_prev": (m, n), "W_D": (n, n, N_D), "W_C": (n, n, N_C),
                  "W_G": (n, N_Gw)}
        self.shapes, self.offsets, size = shapes, {}, 0
        for name in SECTIONS:
            self.offsets[name] = size
            size += math.prod(shapes[name])
        self.size = size
        self.weights = self.offsets["W_D"]        # where the new weights begin
        self.shared = N_Gxi == 0
        self._spans = {name: (self.offsets[name], self.offsets[name] + math.prod(shape), shape)
                       for name, shape in shapes.items()}

    def view(self, buf: np.ndarray, name: str) -> np.ndarray:
        """Section ``name`` of the result array ``buf``."""
        start, stop, shape = self._spans[name]
        return buf[start:stop].reshape(shape)

    def weights_of(self, buf: np.ndarray, offset: int) -> tuple[np.ndarray, ...]:
        """The weights D, C, G held in ``buf`` from ``offset`` on."""
        out, start = [], offset
        for name in ("W_D", "W_C", "W_G"):
            shape = self.shapes[name]
            size = math.prod(shape)
            out.append(buf[start:start + size].reshape(shape))
            start += size
        return tuple(out)


def pack_constants(layout: Layout, chain, net, guard, gains) -> np.ndarray:
    """The constants of :func:`kernels.control_step` in one array: the header
    (:data:`HEADER`, the offsets of :data:`SECTIONS` and the result size), then the fields of
    ``chain``, ``net`` and ``guard`` (:class:`kernels.Chain`, ``Network``, ``Guard``)
    flattened in their order and the ``scalars`` and ``dt`` of ``gains``
    (:class:`kernels.LawGains`; its arrays go apart, :func:`packed_gains`)."""
    m, n = chain.lengths.shape[0], layout.shapes["vectors"][1]
    head = [m, n, layout.shapes["xi_D"][0], layout.shapes["xi_C"][0],
            layout.shapes["xi_G"][0], layout.shapes["W_G"][1], net.shared_xi,
            net.joint_inputs, net.ref_arm, gains.paper_law, gains.update,
            *(layout.offsets[s] for s in SECTIONS), layout.size]
    if len(head) != kernels.HEADER_SIZE:
        raise ValueError(f"constants header of {len(head)} entries, the kernel reads "
                         f"{kernels.HEADER_SIZE}")
    values = [*chain, net.b_D, net.a_D, net.s_D, net.b_C, net.a_C, net.s_C, net.b_G,
              net.a_G, net.s_G, guard.sv_min, *guard[1:], gains.scalars, gains.dt]
    sizes = [3 * m, 2 * m, m, 2 * m, m, net.b_D.size, net.a_D.size, 1, net.b_C.size,
             net.a_C.size, 1, net.b_G.size, net.a_G.size, 1, 1, 3, m * n, m * n, 6, 1]
    flat = [np.ravel(np.asarray(v, dtype=float)) for v in values]
    for v, size in zip(flat, sizes):
        if v.size != size:
            raise ValueError(f"a constant of {v.size} numbers where the kernel reads {size}")
    return np.concatenate([np.asarray(head, dtype=float)] + flat)


def gain_pack(arrays) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """One array holding ``arrays`` one after the other, and each as a view of it in its
    own shape (the gains of :class:`~coord_nn_control.controller.Gains`, so that the kernel
    reads them, as they are in memory, through one argument)."""
    arrays = [np.asarray(a, dtype=float) for a in arrays]
    flat = np.concatenate([a.ravel() for a in arrays])
    views, start = [], 0
    for a in arrays:
        views.append(flat[start:start + a.size].reshape(a.shape))
        start += a.size
    return flat, tuple(views)


def packed_gains(arrays) -> np.ndarray | None:
    """The array that ``arrays`` are consecutive views of (:func:`gain_pack`), else None."""
    base = arrays[0].base
    if not (isinstance(base, np.ndarray) and base.ndim == 1 and base.dtype == float
            and base.flags.c_contiguous):
        return None
    address, start = base.__array_interface__["data"][0], 0
    for a in arrays:
        if a.base is not base or a.dtype != float or not a.flags.c_contiguous \
                or a.__array_interface__["data"][0] != address + 8 * start:
            return None
        start += a.size
    return base if start == base.size else None


class Lazy:
    """A field computed by ``make(instance)`` at its first read and kept in the instance's
    ``__dict__`` (a non-data descriptor: the dataclass's ``__init__``, ``replace`` and copies
    set and read the field as usual)."""

    def __init__(self, make):
        self.make = make

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.make(obj.__dict__["_step"])
        return value


class Step:
    """What the lazy objects of one compiled step are made from: the layout, the result
    array, the measured object state and the guard's figures with the adaptation state."""

    __slots__ = ("layout", "buf", "x", "dx", "status", "latched", "adaptation", "projected",
                 "faults")

    def __init__(self, layout: Layout, buf: np.ndarray, x, dx, status: tuple, latched: bool,
                 adaptation: str, projected: bool, faults: tuple):
        self.layout, self.buf, self.x, self.dx, self.status = layout, buf, x, dx, status
        self.latched, self.adaptation, self.projected = latched, adaptation, projected
        self.faults = faults

    def part(self, name: str) -> np.ndarray:
        return self.layout.view(self.buf, name)


def lazy(cls, step: Step):
    """An instance of the lazy class ``cls`` on ``step`` (no field made yet)."""
    obj = object.__new__(cls)
    obj.__dict__["_step"] = step
    return obj


def vector_field(k: int) -> Lazy:
    """A lazy field: vector ``k`` of the step's ``vectors`` part."""
    return Lazy(lambda s: s.part("vectors")[k])


def arm_field(k: int) -> Lazy:
    """A lazy field: the (m, n) array ``k`` of the step's ``arms`` part."""
    return Lazy(lambda s: s.part("arms")[k])


class StepReference(Reference):
    """:class:`Reference` of a compiled step: x_od, x_od', x_od'' as it used them."""

    x, dx, ddx = vector_field(2), vector_field(3), vector_field(4)


class StepEstimate(Estimate):
    """:class:`Estimate` of a compiled step (xi_G is xi_D when shared)."""

    D = Lazy(lambda s: s.part("DC")[0])
    C = Lazy(lambda s: s.part("DC")[1])
    G = vector_field(1)
    xi = Lazy(lambda s: (s.part("xi_D"), s.part("xi_C"),
                         s.part("xi_D" if s.layout.shared else "xi_G")))


class StepSafety(SafetyReport):
    """:class:`SafetyReport` of a compiled step: tracking at full speed."""

    holding = Lazy(lambda s: False)
    faults = Lazy(lambda s: s.faults)
    latched = Lazy(lambda s: s.latched)
    speed = Lazy(lambda s: 1.0)
    condition = Lazy(lambda s: s.status[1])
    reference_condition = Lazy(lambda s: s.status[2])
    clamped = Lazy(lambda s: s.status[4])
    rate_limited = Lazy(lambda s: s.status[3])
    adaptation = Lazy(lambda s: s.adaptation)
    projected = Lazy(lambda s: s.projected)


class StepWeights(Weights):
    """The new :class:`Weights` of a compiled step, in its result array."""

    D = Lazy(lambda s: s.part("W_D"))
    C = Lazy(lambda s: s.part("W_C"))
    G = Lazy(lambda s: s.part("W_G"))


class StepHold(HoldTarget):
    """The :class:`HoldTarget` of a compiled step: its measured joints and pose, G^_M."""

    q = Lazy(lambda s: s.part("q"))
    x = Lazy(lambda s: s.part("x"))
    G = Lazy(lambda s: s.part("G"))


def flat_weights(weights: Weights) -> tuple[np.ndarray, int]:
    """(array, offset) where ``weights`` lie in the layout of :data:`SECTIONS` (the result
    array itself for a compiled step's new weights, else a packed copy)."""
    if type(weights) is StepWeights:
        step = weights.__dict__["_step"]
        return step.buf, step.layout.weights
    return np.concatenate([np.ravel(weights.D), np.ravel(weights.C), np.ravel(weights.G)]), 0
