!> The one simulation a Python process drives through the f2py layer.
!>
!> Kept out of `asph_api` because f2py must not see derived types; only `asph_api`
!> touches it.
module asph_session
  use asph_state, only: state_t
  implicit none
  private
  public :: sim

  type(state_t), save, target :: sim
end module asph_session
