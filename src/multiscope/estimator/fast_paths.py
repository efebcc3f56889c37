"""Whether the estimator takes its compiled fast paths, or the numpy references they replace.

The fast paths (L_C and L_F in :mod:`~multiscope.estimator.pair_kernel`, the cone test in
:mod:`~multiscope.estimator.sample_grid`, the line model's rows in
:mod:`~multiscope.estimator.line_kernel`, the line memory's entry points in
:mod:`~multiscope.estimator.entry_kernel`, L_P's counts in :func:`multiscope.models.sdf.count_deeper`,
the seating's frames in :meth:`~multiscope.estimator.line_model.LineModel.seated_contacts`) compute what the numpy references compute, to
rounding: their tests hold each to its reference. Rounding is not nothing to a particle
filter, whose resampling and shortlists turn a last bit into another draw, so the two give
trials that can part after a few steps. With :data:`ENABLED` false the estimator takes the
references, which are the arithmetic of the records in ``tests/data``, to the bit: the
tests that hold the estimator to those records set it so. Read at each call.
"""

from __future__ import annotations

#: Take the compiled fast paths (the default); False: the numpy references.
ENABLED = True
