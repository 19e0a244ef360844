!> The always-on checks of the state after each step: cheap O(N) scans that fail loudly,
!> naming the step, the particle (by index and id) and the quantity.  Each rank checks its
!> own particles; the integrator makes every rank agree on the first failure
!> (agree_on_error, which names the rank).
module asph_checks
  use, intrinsic :: ieee_arithmetic, only: ieee_is_finite
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_STATE, ERR_INPUT, raise_error, error_facts_t, set_error_facts
  use asph_state, only: state_t
  use asph_kernel, only: kernel_norm
  implicit none
  private
  public :: check_gas, check_dm, check_neighbours, check_clamps, is_pinned, step_context, state_error

  !> A particle whose own kernel centre gives more than this share of its summed density
  !> has, in effect, no neighbours (on a lattice at the default h_factor = 1.2 the share is
  !> 0.47 in 1D, 0.22 in 2D, 0.10 in 3D: C_D / h_factor^D).
  real(dp), parameter :: isolated_self_share = 0.9_dp
  !> More than this fraction of the gas with a principal length at h_min or h_max: the
  !> clamps, not the density, set the kernels (the answer is the clamp's, not the physics').
  real(dp), parameter :: pinned_fraction_max = 0.5_dp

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
  !> `during`: inside a step (its number is s%step + 1), else after it.
  subroutine report(s, kind, i, id, quantity, value, what, initial, ierr, during)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: kind, quantity, what
    integer, intent(in) :: i
    integer(i8), intent(in) :: id
    real(dp), intent(in) :: value
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    logical, intent(in), optional :: during
    character(len=msg_len) :: text
    integer(i8) :: place
    logical :: inside
    inside = .false.
    if (present(during)) inside = during
    place = i                      ! the particle's place in the loaded set (1-based)
    if (kind == 'gas' .and. allocated(s%gas%seq)) place = s%gas%seq(i)
    if (kind /= 'gas' .and. allocated(s%dm%seq)) place = s%dm%seq(i)
    if (initial) then
      write(text, '(a,i0,a,i0,a,es12.4e3,1x,a)') 'initial conditions: '//kind//' particle ', place, ' (id ', id, &
        '): '//quantity//' = ', value, what
      call raise_error(ERR_INPUT, trim(text), ierr)
    else
      write(text, '(a,i0,a,i0,a,es12.4e3,1x,a)') step_context(s, inside)//': '//kind// &
        ' particle ', place, ' (id ', id, '): '//quantity//' = ', value, what
      call state_error(s, trim(text), id, quantity, ierr, inside)
    end if
  end subroutine report

  !> 'step N (t = ..., dt = ... limited by <criterion> at particle id K)': where a state
  !> error happened and what set the step that led to it.
  function step_context(s, during) result(text)
    type(state_t), intent(in) :: s
    logical, intent(in) :: during        !< inside a step (number s%step + 1) rather than after
    character(len=:), allocatable :: text
    character(len=msg_len) :: buf
    write(buf, '(a,i0,a,es12.5e3,a,es11.4e3)') 'step ', s%step + merge(1, 0, during), ' (t = ', s%t, &
      ', dt = ', s%dt_try
    text = trim(buf)
    if (len_trim(s%dt_criterion) > 0) then
      write(buf, '(a,i0)') ' limited by the '//trim(s%dt_criterion)//' criterion of particle id ', s%dt_particle
      if (s%dt_particle < 0) buf = ' limited by the '//trim(s%dt_criterion)
      text = text//trim(buf)
    end if
    text = text//')'
  end function step_context

  !> Raise a state error (exit code 3) with its facts: the step, the particle, dt, what
  !> limited dt, the quantity.  Before the first step (initial conditions) it is an input
  !> error (exit code 2).
  subroutine state_error(s, text, id, quantity, ierr, during)
    type(state_t), intent(in) :: s
    character(len=*), intent(in) :: text, quantity
    integer(i8), intent(in) :: id
    integer, intent(out) :: ierr
    logical, intent(in) :: during
    call raise_error(ERR_STATE, text, ierr)
    call set_error_facts(error_facts_t(s%step + merge(1, 0, during), id, s%dt_try, s%dt_criterion, quantity))
  end subroutine state_error

  !> After a density sum, before h follows from it: a particle whose own kernel centre
  !> makes up more than isolated_self_share of its density has too few neighbours for its
  !> kernel (an isolated particle, or h collapsing toward 0).  The self term is
  !> m C_D / h^D (ASPH: C_D sqrt(det M) = C_D / h_mean^D), PHYSICS.md §2.1.  Only where h
  !> follows the spacing: not with h_rule = 'pseudo3d' (h ∝ rho^(-1/3) in 1D spans ever
  !> fewer neighbours in voids, by design: Paper I's 1D SPH), nor for an ASPH kernel held
  !> at h_min or h_max (check_clamps counts those).
  subroutine check_neighbours(s, initial, ierr)
    type(state_t), intent(in) :: s
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i, n, nd
    real(dp) :: share, cnorm
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%smoothing%h_rule == 'pseudo3d') return
    n = s%gas%n
    nd = s%cfg%ndim
    cnorm = kernel_norm(nd)
    do i = 1, n
      share = s%gas%m(i)*cnorm/(s%gas%h(i)**nd*s%gas%rho(i))
      if (share > isolated_self_share) then
        if (.not. allocated(s%gas%h_lo)) exit
        if (.not. is_pinned(s, i)) exit
      end if
    end do
    if (i > n) return
    write(text, '(a,f6.3,a,f4.2,a,es11.4e3,a)') 'is too small: its own kernel centre gives ', share, &
      ' of its density (more than ', isolated_self_share, ' means no neighbours within its kernel, h = ', &
      s%gas%h(i), '): too few particles for the kernel (raise h_factor or the particle number)'
    call report(s, 'gas', i, s%gas%id(i), 'neighbour share of density', 1.0_dp - share, trim(text), &
                initial, ierr, .true.)
  end subroutine check_neighbours

  !> ASPH, after the principal lengths were clamped to [h_min, h_max]: if more than
  !> pinned_fraction_max of the gas (on all ranks: n_pinned_all of n_all) sits at a clamp
  !> the clamps set the answer; name one such particle.
  subroutine check_clamps(s, n_pinned_all, initial, ierr)
    type(state_t), intent(in) :: s
    integer, intent(in) :: n_pinned_all
    logical, intent(in) :: initial
    integer, intent(out) :: ierr
    integer :: i
    character(len=msg_len) :: text
    ierr = 0
    if (real(n_pinned_all, dp) <= pinned_fraction_max*real(max(1, s%n_gas_total), dp)) return
    do i = 1, s%gas%n
      if (is_pinned(s, i)) exit
    end do
    if (i > s%gas%n) then             ! the pinned particles live on other ranks
      i = 1
    end if
    write(text, '(a,i0,a,i0,a,es11.4e3,a,es11.4e3,a)') 'sits at a clamp, as do ', n_pinned_all, ' of ', &
      s%n_gas_total, ' gas particles (&asph h_min = ', s%cfg%asph%h_min, ', h_max = ', s%cfg%asph%h_max, &
      '): the clamps, not the density, set the kernels (widen the limits or change h_factor)'
    call report(s, 'gas', i, s%gas%id(i), 'shortest smoothing axis', s%gas%h_lo(i), trim(text), initial, ierr, &
                .true.)
  end subroutine check_clamps


  !> A principal length at h_min or h_max (to round-off).
  logical function is_pinned(s, i)
    type(state_t), intent(in) :: s
    integer, intent(in) :: i
    is_pinned = s%gas%h_lo(i) <= s%cfg%asph%h_min*(1.0_dp + 1e-9_dp) .or. &
                s%gas%h_hi(i) >= s%cfg%asph%h_max*(1.0_dp - 1e-9_dp)
  end function is_pinned
end module asph_checks
