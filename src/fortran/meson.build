# All physics compiles once into asph_core; the HDF5 snapshot module into asph_io, which
# only the standalone program links (the extension writes snapshots with h5py).
core_sources = files(
  'asph_kinds.f90',
  'asph_errors.f90',
  'asph_text.f90',
  'asph_timers.f90',
  'asph_box.f90',
  'asph_particles.f90',
  'asph_kernel.f90',
  'asph_neighbours.f90',
  'asph_physics.f90',
  'asph_viscosity.f90',
  'asph_smoothing.f90',
  'asph_domain.f90',
  'asph_hydro.f90',
  'asph_clock.f90',
  'asph_scene.f90',
  'asph_state.f90',
  'asph_checks.f90',
  'asph_integrator.f90',
  'asph_session.f90',
  'asph_api.f90',
  'asph_pm.f90',
  'asph_pm_api.f90',
)
api_source = files('asph_api.f90', 'asph_pm_api.f90')

asph_core = static_library('asph_core', core_sources,
  dependencies: [mpi, fftw, fftw_mpi],
  pic: true,
)

asph_io = static_library('asph_io', files('asph_snapshot.f90'),
  link_with: asph_core,
  dependencies: [mpi, hdf5],
  pic: true,
)
