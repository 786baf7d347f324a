"""The design stage, in CasADi SX: Lie brackets and F(x), the index sets and frequencies, the
potential and its gradient, the coefficients and the oscillating controls.
"""
