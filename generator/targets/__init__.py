"""Embedded targets: the package cross-compiled for Cortex-M and run under QEMU.
"""
