"""The test suite: one folder per package it tests (rfqd_rt, drivers, scheduler, replay,
bench), each a package so that its modules are tests.<folder>.test_<name> and never
shadow the project's own top-level packages."""
