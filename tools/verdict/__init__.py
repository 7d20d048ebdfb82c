"""The run's verdict: the theory's guarantees checked on a trajectory (docs/verdicts.md).

- :mod:`.hypotheses`: per tick, whether each theorem's hypotheses hold; their windows.
- :mod:`.bounds`: the comparison bounds on ``V = eᵀPe`` that the theorems give.
- :mod:`.checks`: one check per guarantee a robot's design claims, on every window.
- :mod:`.verdict`: PASSED, FAILED or NOT VERIFIED, and why.
- :mod:`.string_growth`: how errors grow along a chain.
"""
