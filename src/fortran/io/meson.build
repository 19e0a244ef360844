# io: HDF5 snapshots and IC files for the standalone program (the extension does not link HDF5).
asph_io = static_library('asph_io',
  files('asph_nml_flatten.f90', 'asph_h5.f90', 'asph_snapshot.f90', 'asph_checkpoint_io.f90', 'asph_posix.c'),
  link_with: asph_core,
  dependencies: [mpi, hdf5],
  pic: true,
)
