# api: the f2py layer. api_source is what f2py wraps (the top-level meson.build); the session
# modules hold the derived types f2py must not see.
api_source = files('asph_api.f90', 'asph_gravity_api.f90', 'asph_pm_api.f90', 'asph_checkpoint_api.f90')
core_sources += api_source + files(
  'asph_session.f90',
  'asph_pm_session.f90',
  'asph_checkpoint_store.f90',
)
