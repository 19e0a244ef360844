# parallel: the MPI decomposition, reductions, migration and halos.
core_sources += files(
  'asph_domain.f90',
  'asph_exchange.f90',
)
