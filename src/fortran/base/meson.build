# base: kinds, errors, text, timers, the stable sort, small matrices (no physics).
core_sources += files(
  'asph_kinds.f90',
  'asph_errors.f90',
  'asph_warnings.f90',
  'asph_text.f90',
  'asph_timers.f90',
  'asph_sort.f90',
  'asph_matrix.f90',
)
