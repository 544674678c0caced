"""Tests of the simulated walker (a package, so that test/sim/test_faults.py and test/nodes/test_faults.py coexist)."""
