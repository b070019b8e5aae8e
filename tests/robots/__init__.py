"""Tests of service.robots (a package so that its module names, e.g. test_user_robot, may repeat elsewhere)."""
