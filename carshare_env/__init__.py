"""carshare-env: a learning environment for digital-twin-empowered cooperative autonomous car-sharing."""

from carshare_env.config import CarShareConfig, ConfigError, load_config

__version__ = "0.1.0"

__all__ = ["CarShareConfig", "ConfigError", "load_config", "__version__"]
