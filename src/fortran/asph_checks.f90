!> The always-on checks of the state after each step: cheap O(N) scans that fail loudly,
!> naming the step, the particle (by id) and the quantity.
module asph_checks
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_STATE, ERR_INPUT, raise_error
  use asph_state, only: state_t
  implicit none
  private
  public :: check_gas, check_dm

contains

  !> `initial`: checking initial conditions (before any density exists); initial
  !> conditions that fail are an input error (exit code 2), a failing step a state error.
  subroutine check_gas(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i, d, ndim
    real(dp) :: L
    ierr = 0
    ndim = s%cfg%ndim
    do i = 1, s%gas%n
      do d = 1, ndim
        if (.not. ieee_is_finite(s%gas%x(d, i))) then
          call fail(i, 'position', s%gas%x(d, i), 'is not finite')
          return
        end if
        if (.not. ieee_is_finite(s%gas%v(d, i))) then
          call fail(i, 'velocity', s%gas%v(d, i), 'is not finite')
          return
        end if
        L = s%cfg%box%size(d)
        if (s%gas%x(d, i) < 0.0_dp .or. s%gas%x(d, i) > L) then
          call fail(i, 'position', s%gas%x(d, i), 'lies outside the box')
          return
        end if
      end do
      if (.not. ieee_is_finite(s%gas%m(i)) .or. .not. (s%gas%m(i) > 0.0_dp)) then
        call fail(i, 'mass', s%gas%m(i), 'is not positive and finite')
        return
      end if
      if (.not. ieee_is_finite(s%gas%u(i))) then
        call fail(i, 'internal energy', s%gas%u(i), 'is not finite')
        return
      end if
      if (.not. (s%gas%u(i) > 0.0_dp)) then
        call fail(i, 'internal energy', s%gas%u(i), 'is not positive')
        return
      end if
      if (.not. ieee_is_finite(s%gas%h(i)) .or. .not. (s%gas%h(i) > 0.0_dp)) then
        call fail(i, 'smoothing length', s%gas%h(i), 'is not positive and finite')
        return
      end if
      if (.not. initial) then
        if (.not. ieee_is_finite(s%gas%rho(i)) .or. .not. (s%gas%rho(i) > 0.0_dp)) then
          call fail(i, 'density', s%gas%rho(i), 'is not positive and finite')
          return
        end if
        if (allocated(s%gas%h_lo)) then      ! ASPH: H positive definite, aspect within its limit
          if (.not. ieee_is_finite(s%gas%h_lo(i)) .or. .not. (s%gas%h_lo(i) > 0.0_dp) .or. &
              .not. ieee_is_finite(s%gas%h_hi(i))) then
            call fail(i, 'shortest smoothing axis', s%gas%h_lo(i), 'is not positive and finite (H not '// &
                      'positive definite)')
            return
          end if
          if (s%gas%h_hi(i) > s%cfg%asph%aspect_max*s%gas%h_lo(i)*(1.0_dp + 1e-9_dp)) then
            call fail(i, 'smoothing tensor aspect ratio', s%gas%h_hi(i)/s%gas%h_lo(i), 'exceeds aspect_max')
            return
          end if
        end if
      end if
    end do

  contains

    subroutine fail(i, quantity, value, what)
      integer, intent(in) :: i
      character(len=*), intent(in) :: quantity, what
      real(dp), intent(in) :: value
      character(len=msg_len) :: text
      if (initial) then
        write(text, '(a,i0,a,i0,a,es12.4,1x,a)') 'initial conditions: gas particle ', i, ' (id ', &
          s%gas%id(i), '): '//quantity//' = ', value, what
        call raise_error(ERR_INPUT, trim(text), ierr)
      else
        write(text, '(a,i0,a,es12.5,a,i0,a,i0,a,es12.4,1x,a)') 'step ', s%step, ' (t = ', s%t, &
          '): gas particle ', i, ' (id ', s%gas%id(i), '): '//quantity//' = ', value, what
        call raise_error(ERR_STATE, trim(text), ierr)
      end if
    end subroutine fail
  end subroutine check_gas

  !> The dark-matter particles: finite positions inside the box and velocities, positive
  !> masses.  `initial` as in check_gas.
  subroutine check_dm(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i, d
    ierr = 0
    do i = 1, s%dm%n
      do d = 1, s%cfg%ndim
        if (.not. ieee_is_finite(s%dm%x(d, i))) then
          call fail(i, 'position', s%dm%x(d, i), 'is not finite')
          return
        end if
        if (.not. ieee_is_finite(s%dm%v(d, i))) then
          call fail(i, 'velocity', s%dm%v(d, i), 'is not finite')
          return
        end if
        if (s%dm%x(d, i) < 0.0_dp .or. s%dm%x(d, i) > s%cfg%box%size(d)) then
          call fail(i, 'position', s%dm%x(d, i), 'lies outside the box')
          return
        end if
      end do
      if (.not. ieee_is_finite(s%dm%m(i)) .or. .not. (s%dm%m(i) > 0.0_dp)) then
        call fail(i, 'mass', s%dm%m(i), 'is not positive and finite')
        return
      end if
    end do

  contains

    subroutine fail(i, quantity, value, what)
      integer, intent(in) :: i
      character(len=*), intent(in) :: quantity, what
      real(dp), intent(in) :: value
      character(len=msg_len) :: text
      if (initial) then
        write(text, '(a,i0,a,i0,a,es12.4,1x,a)') 'initial conditions: dark-matter particle ', i, ' (id ', &
          s%dm%id(i), '): '//quantity//' = ', value, what
        call raise_error(ERR_INPUT, trim(text), ierr)
      else
        write(text, '(a,i0,a,es12.5,a,i0,a,i0,a,es12.4,1x,a)') 'step ', s%step, ' (t = ', s%t, &
          '): dark-matter particle ', i, ' (id ', s%dm%id(i), '): '//quantity//' = ', value, what
        call raise_error(ERR_STATE, trim(text), ierr)
      end if
    end subroutine fail
  end subroutine check_dm
end module asph_checks
