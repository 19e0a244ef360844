!> Small string helpers shared by the scene readers.
module asph_text
  implicit none
  private
  public :: lower_case

contains

  !> ASCII lower case, left-adjusted.
  pure function lower_case(s) result(t)
    character(len=*), intent(in) :: s
    character(len=len(s)) :: t
    integer :: k, c
    t = adjustl(s)
    do k = 1, len(t)
      c = iachar(t(k:k))
      if (c >= 65 .and. c <= 90) t(k:k) = achar(c + 32)
    end do
  end function lower_case
end module asph_text
