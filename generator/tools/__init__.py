"""What users run on a design: simulation, Monte Carlo sweeps, benchmarks and the report.
"""
