"""altguard gateway: routes MAVLink between ground stations and one vehicle, filtering vertical setpoints."""

__version__ = "0.1.0"      # the package's version (pyproject.toml reads it from here)
