!> The simulation box: its size, whether it is periodic, and the geometry that follows
!> (minimum-image separations, wrapping, reflecting walls).  Namelist group `&box`.
module asph_box
  use asph_kinds, only: dp, max_dim, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: box_t, read_box_nml, write_box_nml, min_image, wrap_or_reflect, box_volume

  type :: box_t
    integer :: ndim = 1
    real(dp) :: size(max_dim) = 1.0_dp  !< side lengths; the box is [0, size(d)) in each d
    logical :: periodic = .true.        !< .false.: reflecting walls at 0 and size(d)
  end type box_t

contains

  subroutine read_box_nml(unit, b, ierr)
    integer, intent(in) :: unit
    type(box_t), intent(inout) :: b
    integer, intent(out) :: ierr
    real(dp) :: size(max_dim)
    logical :: periodic
    integer :: ios, d
    character(len=msg_len) :: iom
    namelist /box/ size, periodic
    size = b%size
    periodic = b%periodic
    ierr = 0
    rewind(unit)
    read(unit, nml=box, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &box: '//trim(iom), ierr)
      return
    end if
    do d = 1, b%ndim
      if (.not. (size(d) > 0.0_dp)) then
        call raise_error(ERR_INPUT, 'scene group &box: size must be positive in every dimension', ierr)
        return
      end if
    end do
    b%size = size
    b%periodic = periodic
  end subroutine read_box_nml

  subroutine write_box_nml(unit, b)
    integer, intent(in) :: unit
    type(box_t), intent(in) :: b
    real(dp) :: size(max_dim)
    logical :: periodic
    namelist /box/ size, periodic
    size = b%size
    periodic = b%periodic
    write(unit, nml=box)
  end subroutine write_box_nml

  real(dp) pure function box_volume(box)
    type(box_t), intent(in) :: box
    box_volume = product(box%size(1:box%ndim))
  end function box_volume

  !> Separation x_i - x_j; in a periodic box the nearest image (PHYSICS.md §2.6).
  pure subroutine min_image(box, xi, xj, dx)
    type(box_t), intent(in) :: box
    real(dp), intent(in) :: xi(:), xj(:)
    real(dp), intent(out) :: dx(:)
    integer :: d
    do d = 1, box%ndim
      dx(d) = xi(d) - xj(d)
      if (box%periodic) dx(d) = dx(d) - box%size(d)*anint(dx(d)/box%size(d))
    end do
  end subroutine min_image

  !> After a drift: wrap into [0, L) (periodic) or mirror position and velocity at a wall.
  pure subroutine wrap_or_reflect(box, x, v)
    type(box_t), intent(in) :: box
    real(dp), intent(inout) :: x(:, :), v(:, :)
    integer :: i, d
    real(dp) :: L
    do i = 1, size(x, 2)
      do d = 1, box%ndim
        L = box%size(d)
        if (box%periodic) then
          if (x(d, i) < 0.0_dp .or. x(d, i) >= L) x(d, i) = modulo(x(d, i), L)
          if (x(d, i) >= L) x(d, i) = 0.0_dp   ! modulo can round up to L exactly
        else
          if (x(d, i) < 0.0_dp) then
            x(d, i) = -x(d, i)
            v(d, i) = -v(d, i)
          else if (x(d, i) > L) then
            x(d, i) = 2.0_dp*L - x(d, i)
            v(d, i) = -v(d, i)
          end if
        end if
      end do
    end do
  end subroutine wrap_or_reflect
end module asph_box
