"""Robot profiles as the ``salsa`` orchestrator defines them: the same file
(dataset_schema/robots.toml), read through the workers' package."""

from salsa_workers.profiles import PROFILES  # noqa: F401
