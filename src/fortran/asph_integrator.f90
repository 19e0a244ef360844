!> The KDK leapfrog (PHYSICS.md §1.4 with a = 1 in a static box), the timestep of §1.5,
!> and `evolve`, which advances the state to a target time.
!>
!> One step from t to t + dt:
!>   kick     v += dt/2 a,  u += dt/2 du/dt
!>   drift    x += dt v  (then wrap, or reflect at walls)
!>   forces   at t + dt with the predicted v + dt/2 a and u + dt/2 du/dt
!>   kick     v += dt/2 a', u += dt/2 du/dt'
!>   checks   (always on)
module asph_integrator
  use asph_kinds, only: dp, i8, msg_len
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error
  use asph_state, only: state_t
  use asph_box, only: wrap_or_reflect, box_volume
  use asph_kernel, only: eta_max
  use asph_neighbours, only: build_pairs, pairs_still_complete
  use asph_smoothing, only: h_from_density, predict_h
  use asph_hydro, only: density_sum, force_sum, equation_of_state
  use asph_domain, only: block_range, min_across
  use asph_checks, only: check_gas
  use asph_timers, only: timer_start, timer_stop, PH_NEIGHBOURS, PH_DENSITY, PH_FORCES, &
                         PH_INTEGRATE, PH_CHECKS, PH_TIMESTEP
  implicit none
  private
  public :: start_run, evolve, compute_timestep

  !> Initial density/h iterations: h from the summed density, summed again.
  integer, parameter :: n_initial_h_iterations = 3

contains

  !> Check the loaded particles and compute the forces of the initial state.
  subroutine start_run(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: it
    ierr = 0
    call check_gas(s, .true., ierr)
    if (ierr /= 0) return
    s%rho_bar_gas = sum(s%gas%m)/box_volume(s%cfg%box)
    do it = 1, n_initial_h_iterations
      call ensure_pairs(s, ierr)
      if (ierr /= 0) return
      call timer_start(s%timers, PH_DENSITY)
      call density_sum(s%cfg%box, s%gas, s%pairs, s%dom)
      call h_from_density(s%cfg%smoothing, s%cfg%ndim, s%gas%m, s%gas%rho, s%rho_bar_gas, s%gas%h)
      call timer_stop(s%timers, PH_DENSITY)
    end do
    call hydro_forces(s, s%gas%v, s%gas%u, 0.0_dp, ierr)
    if (ierr /= 0) return
    s%forces_ready = .true.
  end subroutine start_run

  !> Advance toward t_target by at most max_new_steps steps; `reached` tells whether the
  !> state is now at t_target.  Steps are never shortened except to land on t_target, so
  !> the sequence of steps does not depend on how often the caller asks.
  subroutine evolve(s, t_target, max_new_steps, reached, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: t_target
    integer, intent(in) :: max_new_steps
    logical, intent(out) :: reached
    integer, intent(out) :: ierr
    integer :: k
    real(dp) :: dt
    logical :: landing
    character(len=msg_len) :: text
    ierr = 0
    reached = .false.
    if (.not. s%forces_ready) then
      call start_run(s, ierr)
      if (ierr /= 0) return
    end if
    do k = 1, max_new_steps
      if (s%t >= t_target) exit
      if (s%step >= s%cfg%time%max_steps) then
        write(text, '(a,i0,a,es12.5,a)') 'the run reached max_steps = ', s%cfg%time%max_steps, &
          ' at t = ', s%t, ' (raise &time max_steps, or look for a collapsing timestep)'
        call raise_error(ERR_STATE, trim(text), ierr)
        return
      end if
      dt = compute_timestep(s)
      landing = s%t + dt >= t_target
      if (landing) then
        dt = t_target - s%t
      else if (s%t + 2.0_dp*dt > t_target) then
        dt = 0.5_dp*(t_target - s%t)     ! two even steps rather than a sliver
      end if
      call kdk_step(s, dt, ierr)
      if (ierr /= 0) return
      if (landing) s%t = t_target          ! exactly, whatever the round-off of t + dt
    end do
    reached = s%t >= t_target
  end subroutine evolve

  subroutine kdk_step(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    real(dp), allocatable :: v_pred(:, :), u_pred(:)
    ierr = 0
    call timer_start(s%timers, PH_INTEGRATE)
    s%gas%v = s%gas%v + 0.5_dp*dt*s%gas%acc
    s%gas%u = s%gas%u + 0.5_dp*dt*s%gas%dudt
    s%gas%x = s%gas%x + dt*s%gas%v
    call wrap_or_reflect(s%cfg%box, s%gas%x, s%gas%v)
    v_pred = s%gas%v + 0.5_dp*dt*s%gas%acc
    u_pred = s%gas%u + 0.5_dp*dt*s%gas%dudt
    call timer_stop(s%timers, PH_INTEGRATE)

    call hydro_forces(s, v_pred, u_pred, dt, ierr)
    if (ierr /= 0) return

    call timer_start(s%timers, PH_INTEGRATE)
    s%gas%v = s%gas%v + 0.5_dp*dt*s%gas%acc
    s%gas%u = s%gas%u + 0.5_dp*dt*s%gas%dudt
    s%t = s%t + dt
    s%dt = dt
    s%step = s%step + 1
    call timer_stop(s%timers, PH_INTEGRATE)

    call timer_start(s%timers, PH_CHECKS)
    call check_gas(s, .false., ierr)
    call timer_stop(s%timers, PH_CHECKS)
  end subroutine kdk_step

  !> A pair list complete for kernel radii 3h: reused while it still is, else rebuilt
  !> with radii 3h (1 + skin).
  subroutine ensure_pairs(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: lo, hi
    ierr = 0
    call timer_start(s%timers, PH_NEIGHBOURS)
    if (.not. pairs_still_complete(s%cfg%box, s%cfg%neighbours, s%gas%x, eta_max*s%gas%h, s%pairs)) then
      call block_range(s%dom, s%gas%n, lo, hi)
      call build_pairs(s%cfg%box, s%gas%x, eta_max*(1.0_dp + s%cfg%neighbours%skin)*s%gas%h, lo, hi, &
                       s%pairs, ierr)
    end if
    call timer_stop(s%timers, PH_NEIGHBOURS)
  end subroutine ensure_pairs

  !> Density with h predicted over dt from div v, then h from that density, then the
  !> forces.  The pair list is checked (and if need be rebuilt) for both h.
  subroutine hydro_forces(s, vel, u, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: vel(:, :), u(:), dt
    integer, intent(out) :: ierr
    ierr = 0
    if (dt > 0.0_dp) then
      call predict_h(s%cfg%smoothing, s%cfg%ndim, dt, s%gas%divv, s%gas%h)
      call ensure_pairs(s, ierr)
      if (ierr /= 0) return
      call timer_start(s%timers, PH_DENSITY)
      call density_sum(s%cfg%box, s%gas, s%pairs, s%dom)
      call h_from_density(s%cfg%smoothing, s%cfg%ndim, s%gas%m, s%gas%rho, s%rho_bar_gas, s%gas%h)
      call timer_stop(s%timers, PH_DENSITY)
    end if
    call ensure_pairs(s, ierr)
    if (ierr /= 0) return
    call timer_start(s%timers, PH_FORCES)
    if (any(.not. (u > 0.0_dp))) then
      call timer_stop(s%timers, PH_FORCES)
      call report_bad_energy(s, u, ierr)
      return
    end if
    call equation_of_state(s%cfg%hydro, s%gas%rho, u, s%gas%pres, s%gas%cs)
    call force_sum(s%cfg%box, s%gas, s%pairs, s%dom, vel, s%cfg%phys%viscosity /= 'none', s%cfg%visc)
    call timer_stop(s%timers, PH_FORCES)
  end subroutine hydro_forces

  subroutine report_bad_energy(s, u, ierr)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: u(:)
    integer, intent(out) :: ierr
    integer :: i
    character(len=msg_len) :: text
    do i = 1, s%gas%n
      if (.not. (u(i) > 0.0_dp)) exit
    end do
    write(text, '(a,i0,a,i0,a,i0,a,es12.4,a)') 'step ', s%step + 1, ': gas particle ', i, ' (id ', &
      s%gas%id(i), '): predicted internal energy u = ', u(i), ' is not positive (timestep too long?)'
    call raise_error(ERR_STATE, trim(text), ierr)
  end subroutine report_bad_energy

  !> The global step: min over gas of the Courant step (with the viscous signal speed)
  !> and the force step (PHYSICS.md §1.5).
  real(dp) function compute_timestep(s) result(dt)
    type(state_t), intent(inout) :: s
    integer :: i
    real(dp) :: signal, amag, alpha, beta, dt_i
    call timer_start(s%timers, PH_TIMESTEP)
    alpha = 0.0_dp
    beta = 0.0_dp
    if (s%cfg%phys%viscosity /= 'none') then
      alpha = s%cfg%visc%alpha
      beta = s%cfg%visc%beta
    end if
    dt = huge(1.0_dp)
    do i = 1, s%gas%n
      signal = s%gas%cs(i) + 1.2_dp*(alpha*s%gas%cs(i) + beta*s%gas%mu_max(i))
      dt_i = s%cfg%time%cfl*s%gas%h(i)/signal
      amag = sqrt(sum(s%gas%acc(:, i)**2))
      if (amag > 0.0_dp) dt_i = min(dt_i, s%cfg%time%force_coeff*sqrt(s%gas%h(i)/amag))
      dt = min(dt, dt_i)
    end do
    dt = min_across(s%dom, dt)
    call timer_stop(s%timers, PH_TIMESTEP)
  end function compute_timestep
end module asph_integrator
