# The engine's Fortran, one folder per layer (docs/DESIGN.md, "Fortran layers"; the order is
# checked by tests/unit/test_layers.py). Every folder below io/ adds its files to core_sources;
# all physics compiles once into asph_core, the HDF5 snapshot modules into asph_io, which only
# the standalone program links (the extension writes snapshots with h5py).
core_sources = []
subdir('base')
subdir('model')
subdir('parallel')
subdir('hydro')
subdir('gravity')
subdir('run')
subdir('api')

asph_core = static_library('asph_core', core_sources,
  dependencies: [mpi, fftw, fftw_mpi],
  pic: true,
)

subdir('io')
subdir('app')
