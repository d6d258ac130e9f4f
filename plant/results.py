"""Construction of the components' NamedTuple results in the plant's sub-step loop.

``make_result(Cls, (a, b, ...))`` builds the NamedTuple ``Cls`` from a tuple of all its fields
in declaration order, skipping the Python-level ``__new__`` that ``Cls(a, b, ...)`` runs: half
the cost, and the plant builds eight results per sub-step (a tenth of the SC03 closed loop's
wall time). It does not check the field count; tests/test_plant.py checks every result's length.
"""

make_result = tuple.__new__
