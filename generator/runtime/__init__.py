"""The compiled package at run time: the cffi build, its cache, and the :class:`Controller`
bindings.
"""
