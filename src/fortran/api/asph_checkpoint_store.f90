!> The fields of a checkpoint on their way between the Python driver and the engine
!> (asph_checkpoint_api), kept out of the f2py-wrapped module because f2py must not see
!> derived types (as asph_session's sim).
module asph_checkpoint_store
  use asph_checkpoint, only: mem_io_t
  implicit none
  private
  public :: store

  type(mem_io_t), save :: store
end module asph_checkpoint_store
