"""The synthetic urban drive generator: a block city (``city``), GNSS orbits from broadcast
elements (``orbits``), grid-walk ray tracing with reflections and diffraction (``raytrace``)
and the drive itself with its exact truth (``drive``)."""
