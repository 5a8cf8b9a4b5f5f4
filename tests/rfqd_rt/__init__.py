"""Tests of rfqd_rt/."""
