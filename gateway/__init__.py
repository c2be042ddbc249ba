"""altguard gateway: routes MAVLink between ground stations and one vehicle, filtering vertical setpoints."""
