"""The plant's own error: a state outside the region its physics covers."""


class NonPhysicalStateError(ValueError):
    """The plant left the region its physics covers (a pressure off the tables, a heat
    exchanger all liquid or all vapour, a non-finite value)."""
