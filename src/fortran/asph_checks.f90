!> The always-on checks of the state after each step: cheap O(N) scans that fail loudly,
!> naming the step, the particle (by index and id) and the quantity.  Each rank checks its
!> own particles; the integrator makes every rank agree on the first failure
!> (agree_on_error, which names the rank).
module asph_checks
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_STATE, ERR_INPUT, raise_error
  use asph_state, only: state_t
  implicit none
  private
  public :: check_gas, check_dm

contains

  !> Gas: finite positions inside the box and velocities, positive masses, energies and
  !> smoothing lengths; after a step also positive densities and (ASPH) tensors that are
  !> positive definite within aspect_max.  `initial`: checking initial conditions (before
  !> any density exists); initial conditions that fail are an input error (exit code 2),
  !> a failing step a state error.
  subroutine check_gas(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    ierr = 0
    if (.not. allocated(s%gas%m)) return     ! no gas in this run
    call check_motion(s, 'gas', s%gas%x(:, 1:s%gas%n), s%gas%v(:, 1:s%gas%n), s%gas%m(1:s%gas%n), &
                      s%gas%id(1:s%gas%n), initial, i, ierr)
    if (ierr /= 0) return
    do i = 1, s%gas%n
      if (.not. ieee_is_finite(s%gas%u(i))) then
        call report(s, 'gas', i, s%gas%id(i), 'internal energy', s%gas%u(i), 'is not finite', initial, ierr)
        return
      end if
      if (.not. (s%gas%u(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'internal energy', s%gas%u(i), 'is not positive', initial, ierr)
        return
      end if
      if (.not. ieee_is_finite(s%gas%h(i)) .or. .not. (s%gas%h(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'smoothing length', s%gas%h(i), 'is not positive and finite', &
                    initial, ierr)
        return
      end if
      if (initial) cycle
      if (.not. ieee_is_finite(s%gas%rho(i)) .or. .not. (s%gas%rho(i) > 0.0_dp)) then
        call report(s, 'gas', i, s%gas%id(i), 'density', s%gas%rho(i), 'is not positive and finite', initial, ierr)
        return
      end if
      if (allocated(s%gas%h_lo)) then      ! ASPH: H positive definite, aspect within its limit
        if (.not. ieee_is_finite(s%gas%h_lo(i)) .or. .not. (s%gas%h_lo(i) > 0.0_dp) .or. &
            .not. ieee_is_finite(s%gas%h_hi(i))) then
          call report(s, 'gas', i, s%gas%id(i), 'shortest smoothing axis', s%gas%h_lo(i), &
                      'is not positive and finite (H not positive definite)', initial, ierr)
          return
        end if
        if (s%gas%h_hi(i) > s%cfg%asph%aspect_max*s%gas%h_lo(i)*(1.0_dp + 1e-9_dp)) then
          call report(s, 'gas', i, s%gas%id(i), 'smoothing tensor aspect ratio', s%gas%h_hi(i)/s%gas%h_lo(i), &
                      'exceeds aspect_max', initial, ierr)
          return
        end if
      end if
    end do
  end subroutine check_gas

  !> Dark matter: finite positions inside the box and velocities, positive masses.
  subroutine check_dm(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    ierr = 0
    if (.not. allocated(s%dm%m)) return      ! no dark matter in this run
    call check_motion(s, 'dark-matter', s%dm%x, s%dm%v, s%dm%m, s%dm%id, initial, i, ierr)
  end subroutine check_dm

  !> What every particle must satisfy; `bad` is the first offender.
  subroutine check_motion(s, kind, x, v, m, id, initial, bad, ierr)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind
    real(dp), intent(in) :: x(:, :), v(:, :), m(:)
    integer(i8), intent(in) :: id(:)
    logical, intent(in) :: initial
    integer, intent(out) :: bad, ierr
    integer :: i, d
    ierr = 0
    bad = 0
    do i = 1, size(m)
      bad = i
      do d = 1, s%cfg%ndim
        if (.not. ieee_is_finite(x(d, i))) then
          call report(s, kind, i, id(i), 'position', x(d, i), 'is not finite', initial, ierr)
          return
        end if
        if (.not. ieee_is_finite(v(d, i))) then
          call report(s, kind, i, id(i), 'velocity', v(d, i), 'is not finite', initial, ierr)
          return
        end if
        if (x(d, i) < 0.0_dp .or. x(d, i) > s%cfg%box%size(d)) then
          call report(s, kind, i, id(i), 'position', x(d, i), 'lies outside the box', initial, ierr)
          return
        end if
      end do
      if (.not. ieee_is_finite(m(i)) .or. .not. (m(i) > 0.0_dp)) then
        call report(s, kind, i, id(i), 'mass', m(i), 'is not positive and finite', initial, ierr)
        return
      end if
    end do
    bad = 0
  end subroutine check_motion

  !> One line: where (initial conditions, or the step and time), which particle, what.
  subroutine report(s, kind, i, id, quantity, value, what, initial, ierr)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind, quantity, what
    integer, intent(in) :: i
    integer(i8), intent(in) :: id
    real(dp), intent(in) :: value
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    character(len=msg_len) :: text
    integer(i8) :: place
    place = i                      ! the particle's place in the loaded set (1-based)
    if (kind == 'gas' .and. allocated(s%gas%seq)) place = s%gas%seq(i)
    if (kind /= 'gas' .and. allocated(s%dm%seq)) place = s%dm%seq(i)
    if (initial) then
      write(text, '(a,i0,a,i0,a,es12.4,1x,a)') 'initial conditions: '//kind//' particle ', place, ' (id ', id, &
        '): '//quantity//' = ', value, what
      call raise_error(ERR_INPUT, trim(text), ierr)
    else
      write(text, '(a,i0,a,es12.5,a,i0,a,i0,a,es12.4,1x,a)') 'step ', s%step, ' (t = ', s%t, '): '//kind// &
        ' particle ', place, ' (id ', id, '): '//quantity//' = ', value, what
      call raise_error(ERR_STATE, trim(text), ierr)
    end if
  end subroutine report
end module asph_checks
