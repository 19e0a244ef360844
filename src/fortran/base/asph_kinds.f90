!> Kinds and constants shared by every module: real(dp), integer(i8), pi.
module asph_kinds
  use, intrinsic :: iso_fortran_env, only: real64, int64, int32
  implicit none
  private
  public :: dp, i8, i4, pi, sqrt_pi, max_dim, name_len, msg_len, path_len

  integer, parameter :: dp = real64
  integer, parameter :: i8 = int64
  integer, parameter :: i4 = int32
  real(dp), parameter :: pi = 3.14159265358979323846264338327950288_dp
  real(dp), parameter :: sqrt_pi = 1.77245385090551602729816748334114518_dp
  integer, parameter :: max_dim = 3        !< arrays carry ndim <= 3 rows
  integer, parameter :: name_len = 32      !< length of option strings ('sph', 'monaghan', ...)
  integer, parameter :: msg_len = 512      !< length of error messages
  integer, parameter :: path_len = 1024    !< length of file paths
end module asph_kinds
