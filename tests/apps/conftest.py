"""The application tests reuse the trainer tests' generated scenes and loop database."""

from tests.train.conftest import train_data  # noqa: F401  (the session fixture)
