"""The HMI browser tests: a package so that their browser and service end with it (conftest.py)."""
