"""The collector's error, in a module of its own so that `collect.core` and `collect.ray_backend` both
raise it without importing each other."""


class CollectError(ValueError):
    """Bad collection arguments or an output folder that holds different data."""


class GrowFromError(CollectError):
    """--grow-from names a data set that cannot lend its shards (another collection, or none)."""
