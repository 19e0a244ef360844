# run: the scene, the run state, time control, checks and the integrator.
core_sources += files(
  'asph_clock.f90',
  'asph_scene.f90',
  'asph_state.f90',
  'asph_timebins.f90',
  'asph_checks.f90',
  'asph_integrator.f90',
  'asph_checkpoint.f90',
)
