"""Errors that end a command with one line (``cli.main``) and are not about its input."""

from __future__ import annotations


class MissingPackageError(ImportError):
    """An optional package a feature needs is not installed; the message says how to install
    it."""
