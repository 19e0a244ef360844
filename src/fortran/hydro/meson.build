# hydro: SPH and ASPH (kernel, neighbours, smoothing, tensor, viscosity, the pair loop).
core_sources += files(
  'asph_kernel.f90',
  'asph_neighbours.f90',
  'asph_smoothing.f90',
  'asph_htensor.f90',
  'asph_viscosity.f90',
  'asph_flavour.f90',
  'asph_hydro.f90',
)
