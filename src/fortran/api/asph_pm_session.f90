!> The one PM solver the f2py test layer (asph_pm_api) drives.  Kept out of the API module
!> because f2py must not see derived types.
module asph_pm_session
  use asph_pm, only: pm_t
  implicit none
  private
  public :: pm_session

  type(pm_t), save, target :: pm_session
end module asph_pm_session
