"""What the product is checked against: the independent sympy/numpy reference, the checks of
Theorem 1 (``verify``) and the diagnosis of a design.
"""
