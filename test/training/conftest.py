"""Fixtures of the training tests; the helpers live in ``trainingtest_utils`` (a unique module
name, so that importing them never picks up another folder's conftest)."""

from trainingtest_utils import tiny_world  # noqa: F401 - a fixture, registered by import
