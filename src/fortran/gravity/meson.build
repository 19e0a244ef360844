# gravity: the PM solver and the exact 1D sheets, and the gravity the integrator calls.
core_sources += files(
  'asph_pm_options.f90',
  'asph_pm_mesh.f90',
  'asph_pm_clouds.f90',
  'asph_pm_slabs.f90',
  'asph_pm.f90',
  'asph_sheets.f90',
  'asph_gravity.f90',
)
