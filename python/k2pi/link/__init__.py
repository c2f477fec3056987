"""The radar link: Navtech Colossus protocol (sans-I/O parser, socket client and server),
vehicle sensor streams (NMEA 0183, odometer line protocol) and the onboard server.
See ``docs/link.md``."""
