"""Ground truth and measuring tools shared by the tests, the benchmarks and the demo.

Nothing here uses the engine's method: reflections are solved analytically (or, elsewhere,
ray traced by Cycles), so comparing the engine against them is a real check.
"""
