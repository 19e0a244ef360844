# model: what is simulated (the box, the particles, the physics chosen, the background).
core_sources += files(
  'asph_box.f90',
  'asph_particles.f90',
  'asph_physics.f90',
  'asph_cosmology.f90',
)
