"""The mechanics core: BCM chain statics of a cable-driven continuum robot.

One module per idea: :mod:`.bcm` (the beam), :mod:`.capstan` (friction along the cable),
:mod:`.cable` (cable geometry, length and stretch), :mod:`.loads` (the distal free body),
:mod:`.external` (tip wrench, gravity, disk-normal convention), :mod:`.kinematics` (frames),
:mod:`.material` (NiTi law), :mod:`.chain` (the solvers),
:mod:`.reference` (a plain NumPy oracle) and :mod:`.elastica` (the exact beam).  The
compiled kernel behind :mod:`.chain` is private: the design as arrays (``_design_arrays``), the
input checks (``_inputs``), the element layout (``_layout``), the residual (``_residual``), the
Newton solve (``_newton``, ``_linalg``), the batched driver (``_kernel``) and the shape
(``_shape``).
"""
