# All physics compiles once into asph_core; the HDF5 snapshot module into asph_io, which
# only the standalone program links (the extension writes snapshots with h5py).
core_sources = files(
  'asph_kinds.f90',
  'asph_errors.f90',
  'asph_warnings.f90',
  'asph_text.f90',
  'asph_timers.f90',
  'asph_box.f90',
  'asph_particles.f90',
  'asph_sort.f90',
  'asph_kernel.f90',
  'asph_matrix.f90',
  'asph_htensor.f90',
  'asph_neighbours.f90',
  'asph_timebins.f90',
  'asph_physics.f90',
  'asph_viscosity.f90',
  'asph_smoothing.f90',
  'asph_domain.f90',
  'asph_exchange.f90',
  'asph_cosmology.f90',
  'asph_pm_options.f90',
  'asph_pm_mesh.f90',
  'asph_pm_clouds.f90',
  'asph_pm_slabs.f90',
  'asph_pm.f90',
  'asph_sheets.f90',
  'asph_gravity.f90',
  'asph_flavour.f90',
  'asph_hydro.f90',
  'asph_clock.f90',
  'asph_scene.f90',
  'asph_state.f90',
  'asph_checks.f90',
  'asph_integrator.f90',
  'asph_checkpoint.f90',
  'asph_checkpoint_store.f90',
  'asph_session.f90',
  'asph_api.f90',
  'asph_gravity_api.f90',
  'asph_pm_api.f90',
  'asph_checkpoint_api.f90',
)
api_source = files('asph_api.f90', 'asph_gravity_api.f90', 'asph_pm_api.f90', 'asph_checkpoint_api.f90')

asph_core = static_library('asph_core', core_sources,
  dependencies: [mpi, fftw, fftw_mpi],
  pic: true,
)

# The version (configure time) and git revision (build time, as the Python package's
# _build_info.py) of the standalone program: a generated module asph_build_info.
build_info_in = configure_file(input: 'asph_build_info.f90.in', output: 'asph_build_info.f90.vcs',
  configuration: {'VERSION': meson.project_version(), 'VCS_TAG': '@VCS_TAG@'})
build_info_f90 = vcs_tag(input: build_info_in, output: 'asph_build_info.f90',
  command: ['git', '-C', meson.project_source_root(), 'rev-parse', '--short=12', 'HEAD'],
  fallback: 'unknown')

asph_io = static_library('asph_io',
  [files('asph_nml_flatten.f90', 'asph_h5.f90', 'asph_snapshot.f90', 'asph_checkpoint_io.f90', 'asph_posix.c'),
   build_info_f90],
  link_with: asph_core,
  dependencies: [mpi, hdf5],
  pic: true,
)
