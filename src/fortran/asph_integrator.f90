!> The KDK leapfrog (PHYSICS.md §1.4 with a = 1 in a static box), the timestep of §1.5,
!> and `evolve`, which advances the state to a target time.
!>
!> One step from t to t + dt:
!>   kick     v += dt/2 a,  u += dt/2 du/dt
!>   drift    x += dt v  (then wrap, or reflect at walls)
!>   forces   at t + dt with the predicted v + dt/2 a and u + dt/2 du/dt
!>   kick     v += dt/2 a', u += dt/2 du/dt'
!>   checks   (always on)
!>
!> With expansion = 'eds' the state is advanced in superconformal time tau (the scene's
!> times are scale factors, s%t = a): the comoving KDK of §1.4 in the variables of §1.3,
!> p = a^2 dx/dt, u~, with the exact factors of asph_cosmology (drift dtau, hydro kick
!> dtau/2 for gamma = 5/3, gravity kick int a dtau over each half step; a_(n+1/2) halves
!> tau).  With gravity = 'pm' gas and dark matter feel g~ from asph_gravity, kicked with
!> F_kick,g (dt/2 in a static box).
module asph_integrator
  use asph_kinds, only: dp, i8, msg_len, name_len
  use asph_errors, only: ERR_INPUT, raise_error
  use asph_state, only: state_t
  use asph_box, only: wrap_or_reflect, box_volume
  use asph_kernel, only: eta_max
  use asph_neighbours, only: build_pairs, pairs_still_complete, max_displacement2, count_reuse
  use asph_smoothing, only: h_from_density, predict_h
  use asph_hydro, only: density_sum, force_sum, equation_of_state, force_options_t
  use asph_htensor, only: resolve_asph_limits, metric_from_h, derive_shape, evolve_metric, &
                          impose_volume_and_limits, ideal_h_blend, max_strain_rate
  use asph_viscosity, only: inverts_within
  use asph_particles, only: allocate_gas_extras
  use asph_domain, only: max_across, all_across, agree_on_error, set_slabs
  use asph_exchange, only: migrate_gas, migrate_dm, build_halo, refresh_halo, keep_owned_gas, keep_owned_dm, &
                           dm_outside_slab
  use mpi_f08, only: MPI_Allreduce, MPI_Bcast, MPI_DOUBLE_PRECISION, MPI_MIN, MPI_MAX, MPI_SUM, MPI_INTEGER, &
                     MPI_INTEGER8, MPI_2DOUBLE_PRECISION, MPI_MINLOC
  use asph_checks, only: check_gas, check_dm, check_neighbours, check_clamps, is_pinned, step_context, &
                         state_error
  use asph_timers, only: timer_start, timer_stop, PH_NEIGHBOURS, PH_DENSITY, PH_FORCES, &
                         PH_INTEGRATE, PH_CHECKS, PH_TIMESTEP, PH_SMOOTHING, PH_GRAVITY
  use asph_cosmology, only: eds_tau, eds_a, eds_kick, eds_hubble_tau
  use asph_gravity, only: gravity_start, gravity_accelerations
  implicit none
  private
  public :: start_run, evolve, compute_timestep

  !> Initial density/h iterations: h from the summed density, summed again.
  integer, parameter :: n_initial_h_iterations = 3

contains

  !> Check the loaded particles, share them out over the slabs and compute the forces of
  !> the initial state.  Every rank must have loaded the same particles.
  subroutine start_run(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: it
    logical :: fresh_tensors
    ierr = 0
    call check_gas(s, .true., ierr)
    if (ierr == 0) call check_same_particles_everywhere(s, ierr)
    if (ierr /= 0) return
    s%n_gas_total = s%gas%n
    s%n_dm_total = s%dm%n
    call start_gravity_and_expansion(s, ierr)
    if (ierr /= 0) return
    if (has_gas(s)) then
      s%rho_bar_gas = sum(s%gas%m)/box_volume(s%cfg%box)
      fresh_tensors = aniso(s) .and. .not. allocated(s%gas%metric)
      call allocate_gas_extras(s%gas, s%cfg%ndim, aniso(s), needs_gradient(s), switched(s), &
                               aniso(s) .and. s%cfg%asph%ideal_h_weight > 0.0_dp, &
                               s%cfg%phys%gravity /= 'none')
      if (aniso(s)) then
        call resolve_asph_limits(s%cfg%asph, s%cfg%box%size(1:s%cfg%ndim))
        call check_asph_limits(s, ierr)
        if (ierr /= 0) return
        if (fresh_tensors) then      ! no tensors given with the particles: start isotropic
          do it = 1, s%gas%n
            s%gas%metric(:, :, it) = metric_from_h(s%cfg%ndim, s%gas%h(it))
          end do
        end if
        call update_shapes(s)
      end if
      s%gas%vf = s%gas%v
      s%gas%uf = s%gas%u
    end if
    call share_out(s)
    call gravity_pass(s, ierr)
    if (ierr /= 0) return
    if (.not. has_gas(s)) then     ! dark matter only: no neighbour search, no hydro
      s%forces_ready = .true.
      return
    end if
    do it = 1, n_initial_h_iterations
      call density_pass(s, ierr)
      if (ierr /= 0) return
    end do
    if (switched(s)) s%gas%visc_on = 0.0_dp
    call hydro_forces(s, 0.0_dp, ierr)
    if (ierr /= 0) return
    if (switched(s)) then          ! the switch needs a velocity gradient: evaluate again
      call update_switch(s)
      call hydro_forces(s, 0.0_dp, ierr)
      if (ierr /= 0) return
    end if
    s%forces_ready = .true.
  end subroutine start_run

  !> The slabs (the PM's planes with gravity = 'pm', else equal cuts of the slab axis), and
  !> each rank keeps its own particles, in cell order (asph_exchange).
  subroutine share_out(s)
    type(state_t), intent(inout) :: s
    integer :: nd
    nd = s%cfg%ndim
    if (s%grav%pm%ready .and. s%grav%pm%distributed) then
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic, s%grav%pm%start_all, s%grav%pm%n)
      s%order_cells = s%grav%pm%n
    else
      call set_slabs(s%dom, nd, s%cfg%box%size(nd), s%cfg%box%periodic)
      s%order_cells = max(1, nint(real(max(1, s%n_gas_total + s%n_dm_total), dp)**(1.0_dp/nd)))
      if (s%grav%pm%ready) s%order_cells = s%grav%pm%n
    end if
    if (allocated(s%gas%m)) then
      call keep_owned_gas(s%dom, nd, s%gas)
      call migrate_gas(s%dom, nd, s%cfg%box%size, s%order_cells, s%gas)   ! the cell order
    end if
    if (allocated(s%dm%m)) then
      call keep_owned_dm(s%dom, nd, s%dm)
      call migrate_dm(s%dom, nd, s%cfg%box%size, s%order_cells, s%dm)
    end if
    s%shared_out = .true.
  end subroutine share_out

  !> The engine shares out what every rank loaded: the ranks must agree on it (a cheap
  !> fingerprint: the counts and the sums of masses and positions).
  subroutine check_same_particles_everywhere(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    real(dp) :: f(4), lo(4), hi(4)
    integer :: e
    ierr = 0
    if (s%dom%nranks == 1) return
    f = 0.0_dp
    f(1) = s%gas%n
    f(2) = s%dm%n
    if (s%gas%n > 0) f(3) = sum(s%gas%m) + sum(s%gas%x)
    if (s%dm%n > 0) f(4) = sum(s%dm%m) + sum(s%dm%x)
    call MPI_Allreduce(f, lo, 4, MPI_DOUBLE_PRECISION, MPI_MIN, s%dom%comm, e)
    call MPI_Allreduce(f, hi, 4, MPI_DOUBLE_PRECISION, MPI_MAX, s%dom%comm, e)
    if (any(lo /= hi)) call raise_error(ERR_INPUT, 'the MPI ranks loaded different particles: every rank '// &
                                        'must load the same initial conditions (the engine shares them out)', ierr)
  end subroutine check_same_particles_everywhere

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
    real(dp) :: dt, w, w_target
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
        write(text, '(a,i0,a)') ': the run reached max_steps = ', s%cfg%time%max_steps, &
          ' (raise &time max_steps, or look for a collapsing timestep)'
        call state_error(s, step_context(s, .true.)//trim(text), s%dt_particle, 'steps', ierr, .true.)
        return
      end if
      dt = compute_timestep(s)
      w = s%t                              ! the integration variable: t, or tau
      w_target = t_target
      if (expanding(s)) then
        w = s%tau
        w_target = eds_tau(t_target)
      end if
      s%dt_try = dt
      landing = w + dt >= w_target
      if (.not. landing .and. dt < dt_floor(s, t_target)) then   ! a collapsing timestep
        write(text, '(a,es11.4e3,a,es9.2e3,a)') ': the timestep fell below its floor ', dt_floor(s, t_target), &
          ' (&time dt_min_fraction = ', s%cfg%time%dt_min_fraction, ' of the output interval)'
        call state_error(s, step_context(s, .true.)//trim(text), s%dt_particle, 'timestep', ierr, .true.)
        return
      end if
      if (landing) then
        dt = w_target - w
      else if (w + 2.0_dp*dt > w_target) then
        dt = 0.5_dp*(w_target - w)         ! two even steps rather than a sliver
      end if
      if (dt < s%dt_try) s%dt_criterion = 'output time'
      s%dt_try = dt
      call kdk_step(s, dt, ierr)
      if (ierr /= 0) return
      if (landing) then                    ! exactly, whatever the round-off of t + dt
        s%t = t_target
        if (expanding(s)) s%tau = w_target
      end if
    end do
    reached = s%t >= t_target
  end subroutine evolve

  !> One step of dt in the integration variable (t, or tau with expansion), PHYSICS.md §1.4:
  !>   kick   p += F_kick,h(a_n, a_h) A + F_kick,g(a_n, a_h) g~,  u += F_drift(a_n, a_h) du/dtau
  !>   drift  x += F_drift(a_n, a_n+1) p  (then wrap, or reflect at walls)
  !>   forces at n+1 with the predicted p + F_kick,h(a_h, a_n+1) A + F_kick,g(a_h, a_n+1) g~
  !>   kick   with the factors of (a_h, a_n+1)
  !> In a static box every kick factor is dt/2 and the drift dt (the arithmetic of the
  !> foundation's step, bit for bit).
  subroutine kdk_step(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    real(dp) :: fd, kh1, kh2, kg1, kg2, a_new, tau_new
    logical :: gravity
    integer :: n
    ierr = 0
    gravity = s%cfg%phys%gravity /= 'none'
    call timer_start(s%timers, PH_INTEGRATE)
    call step_factors(s, dt, fd, kh1, kh2, kg1, kg2, a_new, tau_new)
    if (has_gas(s)) then          ! the own particles; the halo copies are refreshed later
      n = s%gas%n
      associate (x => s%gas%x(:, 1:n), v => s%gas%v(:, 1:n), u => s%gas%u(1:n), acc => s%gas%acc(:, 1:n), &
                 dudt => s%gas%dudt(1:n))
        v = v + kh1*acc
        if (gravity) v = v + kg1*s%gas%gacc(:, 1:n)
        u = u + kh1*dudt
        x = x + fd*v
        call wrap_or_reflect(s%cfg%box, x, v)
        s%gas%vf(:, 1:n) = v + kh2*acc
        if (gravity) s%gas%vf(:, 1:n) = s%gas%vf(:, 1:n) + kg2*s%gas%gacc(:, 1:n)
        s%gas%uf(1:n) = u + kh2*dudt
      end associate
    end if
    if (allocated(s%dm%m)) then
      s%dm%v = s%dm%v + kg1*s%dm%acc
      s%dm%x = s%dm%x + fd*s%dm%v
      call wrap_or_reflect(s%cfg%box, s%dm%x, s%dm%v)
      if (dm_outside_slab(s%dom, s%dm)) call migrate_dm(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%dm)
    end if
    if (expanding(s)) s%hubble_tau = eds_hubble_tau(a_new)   ! the forces are those at a_n+1
    call timer_stop(s%timers, PH_INTEGRATE)

    call forces(s, dt, ierr)
    if (ierr /= 0) return

    call timer_start(s%timers, PH_INTEGRATE)
    if (has_gas(s)) then
      n = s%gas%n
      s%gas%v(:, 1:n) = s%gas%v(:, 1:n) + kh2*s%gas%acc(:, 1:n)
      if (gravity) s%gas%v(:, 1:n) = s%gas%v(:, 1:n) + kg2*s%gas%gacc(:, 1:n)
      s%gas%u(1:n) = s%gas%u(1:n) + kh2*s%gas%dudt(1:n)
    end if
    if (allocated(s%dm%m)) s%dm%v = s%dm%v + kg2*s%dm%acc
    if (expanding(s)) then
      s%t = a_new
      s%tau = tau_new
    else
      s%t = s%t + dt
    end if
    s%dt = dt
    s%step = s%step + 1
    call timer_stop(s%timers, PH_INTEGRATE)

    call timer_start(s%timers, PH_CHECKS)
    call check_gas(s, .false., ierr)
    if (ierr == 0) call check_dm(s, .false., ierr)
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_CHECKS)
  end subroutine kdk_step

  !> Drift and half-step kick factors of a step dt (§1.4).  EdS: the step is in tau, so the
  !> drift is dt and the hydro kicks (F_kick,h = F_drift, gamma = 5/3) are the half steps
  !> in tau; the gravity kicks are int a dtau = 2 (a2^1/2 - a1^1/2) over each half.
  subroutine step_factors(s, dt, fd, kh1, kh2, kg1, kg2, a_new, tau_new)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: dt
    real(dp), intent(out) :: fd, kh1, kh2, kg1, kg2, a_new, tau_new
    real(dp) :: a_half
    fd = dt
    kh1 = 0.5_dp*dt
    kh2 = 0.5_dp*dt
    kg1 = kh1
    kg2 = kh2
    a_new = s%t
    tau_new = s%tau
    if (.not. expanding(s)) return
    tau_new = s%tau + dt
    a_half = eds_a(s%tau + 0.5_dp*dt)
    a_new = eds_a(tau_new)
    kh2 = dt - kh1
    kg1 = eds_kick(s%t, a_half)
    kg2 = eds_kick(a_half, a_new)
  end subroutine step_factors

  !> Gravity (PM: gas and dark matter together) and the hydro forces of the current state.
  subroutine forces(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    call gravity_pass(s, ierr)
    if (ierr /= 0) return
    if (has_gas(s)) call hydro_forces(s, dt, ierr)
  end subroutine forces

  !> g~ of the own gas and dark matter, when the scene has gravity.  Collective.
  subroutine gravity_pass(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    ierr = 0
    if (s%cfg%phys%gravity == 'none') return
    call timer_start(s%timers, PH_GRAVITY)
    call gravity_accelerations(s%grav, s%dom, s%cfg%ndim, s%gas, s%dm, ierr)
    call timer_stop(s%timers, PH_GRAVITY)
    call agree_on_error(s%dom, ierr)
  end subroutine gravity_pass

  !> The dark matter's initial check, the EdS clock (tau, d ln a/d tau) and its checks, and
  !> with gravity the PM mesh (the initial accelerations follow once the particles are
  !> shared out over its slabs).
  subroutine start_gravity_and_expansion(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    real(dp) :: total
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%phys%hydro /= 'none' .and. s%gas%n == 0) then
      call raise_error(ERR_INPUT, 'the scene has gas (hydro = '''//trim(s%cfg%phys%hydro)// &
                       ''') but no gas particles were loaded', ierr)
      return
    end if
    if (s%cfg%phys%dark_matter .neqv. s%dm%n > 0) then
      call raise_error(ERR_INPUT, 'the scene''s dark_matter and the loaded dark-matter particles disagree', ierr)
      return
    end if
    call check_dm(s, .true., ierr)
    if (ierr /= 0) return
    s%hubble_tau = 0.0_dp
    if (expanding(s)) then
      if (abs(s%t - s%cfg%time%a_start) > 1.0e-12_dp*s%cfg%time%a_start) then
        write(text, '(a,es16.9,a,es16.9)') 'the initial conditions are at scale factor ', s%t, &
          ', the scene''s &time a_start is ', s%cfg%time%a_start
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
      total = 0.0_dp
      if (s%gas%n > 0) total = total + sum(s%gas%m)
      if (s%dm%n > 0) total = total + sum(s%dm%m)
      if (abs(total/box_volume(s%cfg%box) - 1.0_dp) > 1.0e-9_dp) then
        write(text, '(a,es16.9,a)') 'expansion = ''eds'': the mean total comoving density is ', &
          total/box_volume(s%cfg%box), '; the code units of PHYSICS.md 1.6 need 1 (masses sum to 1)'
        call raise_error(ERR_INPUT, trim(text), ierr)
        return
      end if
      s%tau = eds_tau(s%t)
      s%hubble_tau = eds_hubble_tau(s%t)
    end if
    if (s%cfg%phys%gravity == 'none') return
    call timer_start(s%timers, PH_GRAVITY)
    call gravity_start(s%grav, s%cfg%pm, s%cfg%ndim, s%cfg%box%size(1), s%dom, ierr, &
                       s%cfg%phys%gravity == 'sheets', s%gas%n + s%dm%n)
    call timer_stop(s%timers, PH_GRAVITY)
  end subroutine start_gravity_and_expansion

  logical function expanding(s)
    type(state_t), intent(in) :: s
    expanding = s%cfg%phys%expansion == 'eds'
  end function expanding

  logical function has_gas(s)
    type(state_t), intent(in) :: s
    has_gas = s%cfg%phys%hydro /= 'none'
  end function has_gas

  !> A pair list complete for kernel radii 3h: reused while it still is (on every rank:
  !> the test uses the largest displacement of any particle), else rebuilt with radii
  !> 3h (1 + skin): the particles migrate to their slabs, the halo is rebuilt for these
  !> radii, and the pairs are listed.  Collective.
  subroutine ensure_pairs(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    real(dp) :: d2max, eta_cut
    real(dp), allocatable :: radius(:)
    logical :: ok
    ierr = 0
    call timer_start(s%timers, PH_NEIGHBOURS)
    d2max = max_across(s%dom, max_displacement2(s%cfg%box, s%gas%x, s%pairs))
    if (aniso(s)) then            ! pairs inside either ellipsoid |G x| < 3 (1 + skin)
      ok = pairs_still_complete(s%cfg%box, s%cfg%neighbours, s%gas%x, eta_max*s%gas%h_hi, s%pairs, d2max, &
                                s%gas%gmap, s%gas%h_lo)
    else
      ok = pairs_still_complete(s%cfg%box, s%cfg%neighbours, s%gas%x, eta_max*s%gas%h, s%pairs, d2max)
    end if
    if (all_across(s%dom, ok)) then
      call count_reuse(s%pairs)
      call timer_stop(s%timers, PH_NEIGHBOURS)
      return
    end if
    eta_cut = eta_max*(1.0_dp + s%cfg%neighbours%skin)
    call migrate_gas(s%dom, s%cfg%ndim, s%cfg%box%size, s%order_cells, s%gas)
    if (aniso(s)) then
      radius = eta_cut*s%gas%h_hi(1:s%gas%n)
    else
      radius = eta_cut*s%gas%h(1:s%gas%n)
    end if
    call build_halo(s%dom, s%cfg%ndim, radius, s%gas, s%halo)
    if (aniso(s)) then
      call build_pairs(s%cfg%box, s%gas%x, eta_cut*s%gas%h_hi, 1, size(s%gas%m), s%pairs, ierr, s%gas%metric, &
                       eta_cut, s%gas%n)
    else
      call build_pairs(s%cfg%box, s%gas%x, eta_cut*s%gas%h, 1, size(s%gas%m), s%pairs, ierr, n_owned=s%gas%n)
    end if
    call agree_on_error(s%dom, ierr)
    call timer_stop(s%timers, PH_NEIGHBOURS)
  end subroutine ensure_pairs

  !> Density with h (or the ASPH tensor) carried over dt by the flow, then h (or the
  !> tensor's volume) from that density, the shock-tracking switch, and the forces, all
  !> with the velocity and energy in gas%vf, gas%uf.  dt = 0: the forces only.
  subroutine hydro_forces(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    integer :: i, n
    ierr = 0
    n = s%gas%n
    if (dt > 0.0_dp) then
      call timer_start(s%timers, PH_SMOOTHING)
      if (aniso(s)) then          ! M <- E^T M E with the last velocity gradient (eq. 3.3)
        do i = 1, n
          call evolve_metric(s%cfg%ndim, dt, s%gas%sigma(:, :, i), s%gas%metric(:, :, i))
          call derive_shape(s%cfg%ndim, s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), &
                            s%gas%h_hi(i), s%gas%h(i))
        end do
      else
        call predict_h(s%cfg%smoothing, s%cfg%ndim, dt, s%gas%divv(1:n), s%gas%h(1:n))
      end if
      call timer_stop(s%timers, PH_SMOOTHING)
      call density_pass(s, ierr)
      if (ierr /= 0) return
      if (switched(s)) call update_switch(s)
    end if
    call force_pass(s, dt, ierr)
  end subroutine hydro_forces

  !> Before every pair sum: the halo takes its owners' present values, then the pair list is
  !> checked (and if need be rebuilt) for them.  Collective.
  subroutine refresh_and_check_pairs(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    call timer_start(s%timers, PH_NEIGHBOURS)
    call refresh_halo(s%dom, s%cfg%ndim, s%gas, s%halo)
    call timer_stop(s%timers, PH_NEIGHBOURS)
    call ensure_pairs(s, ierr)
  end subroutine refresh_and_check_pairs

  !> The halo takes its owners' values, the pair list is checked, and the density of the
  !> own particles is summed; then their h (or tensor volume) follows from it.
  subroutine density_pass(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    call refresh_and_check_pairs(s, ierr)
    if (ierr /= 0) return
    call timer_start(s%timers, PH_DENSITY)
    call density_sum(s%cfg%box, s%gas, s%pairs, aniso(s))
    call check_neighbours(s, .not. s%forces_ready, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) then
      call timer_stop(s%timers, PH_DENSITY)
      return
    end if
    call smoothing_from_density(s)
    if (aniso(s)) call check_pinned(s, ierr)
    call timer_stop(s%timers, PH_DENSITY)
  end subroutine density_pass

  !> ASPH: most of the gas at h_min or h_max is an error (asph_checks' check_clamps).
  !> Collective.
  subroutine check_pinned(s, ierr)
    type(state_t), intent(inout) :: s
    integer, intent(out) :: ierr
    integer :: i, mine, total, e
    mine = 0
    do i = 1, s%gas%n
      if (is_pinned(s, i)) mine = mine + 1
    end do
    total = mine
    if (s%dom%nranks > 1) call MPI_Allreduce(mine, total, 1, MPI_INTEGER, MPI_SUM, s%dom%comm, e)
    call check_clamps(s, total, .not. s%forces_ready, ierr)
    if (s%dom%nranks > 1 .and. ierr /= 0 .and. mine == 0) ierr = 0   ! a rank that holds one names it
    call agree_on_error(s%dom, ierr)
  end subroutine check_pinned

  !> ASPH's limits once resolved from the box (input errors, before any step): h_min
  !> below h_max, and h_max at least the smoothing length of the mean density,
  !> h_factor (V/N)^(1/D); below it every kernel would be pinned at h_max.
  subroutine check_asph_limits(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    real(dp) :: h_mean
    character(len=msg_len) :: text
    ierr = 0
    if (s%cfg%asph%h_min > s%cfg%asph%h_max) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', s%cfg%asph%h_min, &
        ' exceeds h_max = ', s%cfg%asph%h_max, ' (h_max = 0: the smallest box side / 8)'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    h_mean = s%cfg%smoothing%h_factor*(box_volume(s%cfg%box)/max(1, s%n_gas_total))**(1.0_dp/s%cfg%ndim)
    if (s%cfg%asph%h_max < h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_max = ', s%cfg%asph%h_max, &
        ' is below the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_max'
      call raise_error(ERR_INPUT, trim(text), ierr)
      return
    end if
    if (s%cfg%asph%h_min > h_mean) then
      write(text, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &asph: h_min = ', s%cfg%asph%h_min, &
        ' exceeds the smoothing length at the mean density, h_factor (V/N)^(1/D) = ', h_mean, &
        ': every kernel would be pinned at h_min'
      call raise_error(ERR_INPUT, trim(text), ierr)
    end if
  end subroutine check_asph_limits

  !> The halo takes its owners' values (densities, tensors, switches), the pair list is
  !> checked, and the forces of the own particles are summed.
  subroutine force_pass(s, dt, ierr)
    type(state_t), intent(inout) :: s
    real(dp), intent(in) :: dt
    integer, intent(out) :: ierr
    type(force_options_t) :: opt
    integer :: n
    call refresh_and_check_pairs(s, ierr)
    if (ierr /= 0) return
    call timer_start(s%timers, PH_FORCES)
    n = s%gas%n
    if (any(.not. (s%gas%uf(1:n) > 0.0_dp))) call report_bad_energy(s, ierr)
    call agree_on_error(s%dom, ierr)
    if (ierr /= 0) then
      call timer_stop(s%timers, PH_FORCES)
      return
    end if
    call equation_of_state(s%cfg%hydro, s%gas%rho, s%gas%uf, s%gas%pres, s%gas%cs)
    opt%aniso = aniso(s)
    opt%viscous = s%cfg%phys%viscosity /= 'none'
    opt%switched = switched(s)
    opt%heat_switched = opt%switched .and. s%cfg%visc%heating == 'switched'
    opt%balsara = s%cfg%visc%balsara .and. opt%viscous
    opt%gradient = needs_gradient(s)
    opt%moments = allocated(s%gas%psi)
    if (opt%switched) opt%dt_cross = max(dt, s%dt)
    if (expanding(s)) opt%hubble = s%hubble_tau
    if (opt%moments) s%gas%psi = 0.0_dp
    if (opt%moments) then
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc, s%gas%psi)
    else
      call force_sum(s%cfg%box, s%gas, s%pairs, opt, s%cfg%visc)
    end if
    call timer_stop(s%timers, PH_FORCES)
  end subroutine force_pass

  !> After a density sum: SPH h from the density rule; ASPH the tensor's volume from the
  !> density (and the optional ideal-H nudge), the limits, and the derived shapes.
  subroutine smoothing_from_density(s)
    type(state_t), intent(inout) :: s
    integer :: i, n
    if (.not. aniso(s)) then
      n = s%gas%n
      call h_from_density(s%cfg%smoothing, s%cfg%ndim, s%gas%m(1:n), s%gas%rho(1:n), s%rho_bar_gas, s%gas%h(1:n))
      return
    end if
    do i = 1, s%gas%n
      if (allocated(s%gas%psi)) call ideal_h_blend(s%cfg%asph, s%cfg%ndim, s%gas%psi(:, :, i), s%gas%metric(:, :, i))
      call impose_volume_and_limits(s%cfg%asph, s%cfg%ndim, s%cfg%smoothing%h_factor, s%gas%m(i), s%gas%rho(i), &
                                    s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), s%gas%h_hi(i), &
                                    s%gas%h(i))
    end do
  end subroutine smoothing_from_density

  !> G = M^(1/2), the shortest/longest principal lengths, and h = their geometric mean.
  subroutine update_shapes(s)
    type(state_t), intent(inout) :: s
    integer :: i
    do i = 1, s%gas%n
      call derive_shape(s%cfg%ndim, s%gas%metric(:, :, i), s%gas%gmap(:, :, i), s%gas%h_lo(i), s%gas%h_hi(i), &
                        s%gas%h(i))
    end do
  end subroutine update_shapes

  !> Paper I's switch (PHYSICS.md §4.1): on while the kernel would invert within the
  !> horizon, or a pair would cross within a step; held for switch_hold steps.
  subroutine update_switch(s)
    type(state_t), intent(inout) :: s
    integer :: i
    real(dp) :: horizon
    horizon = s%cfg%visc%switch_horizon*switch_reference_time(s)
    do i = 1, s%gas%n
      if (inverts_within(s%cfg%ndim, s%gas%sigma(:, :, i), horizon) .or. s%gas%approach(i) > 0.0_dp) then
        s%gas%visc_hold(i) = s%cfg%visc%switch_hold
        s%gas%visc_on(i) = 1.0_dp
      else if (s%gas%visc_hold(i) > 0) then
        s%gas%visc_hold(i) = s%gas%visc_hold(i) - 1
        s%gas%visc_on(i) = 1.0_dp
      else
        s%gas%visc_on(i) = 0.0_dp
      end if
    end do
  end subroutine update_switch

  !> t_ref of the switch's horizon: with expansion the Hubble time 1/(d ln a / d tau);
  !> in a static box switch_time if given, else 10 t_end, so that at the default
  !> switch_horizon = 0.1 a kernel fires when it would invert within the run's duration.
  real(dp) function switch_reference_time(s) result(t_ref)
    type(state_t), intent(in) :: s
    if (expanding(s)) then          ! the Hubble time in tau units (PHYSICS.md §4.1)
      t_ref = 1.0_dp/s%hubble_tau
      return
    end if
    t_ref = s%cfg%visc%switch_time
    if (t_ref <= 0.0_dp) t_ref = 10.0_dp*s%cfg%time%t_end
  end function switch_reference_time

  logical function aniso(s)
    type(state_t), intent(in) :: s
    aniso = s%cfg%phys%hydro == 'asph'
  end function aniso

  logical function switched(s)
    type(state_t), intent(in) :: s
    switched = s%cfg%phys%viscosity == 'shock_tracking'
  end function switched

  logical function needs_gradient(s)
    type(state_t), intent(in) :: s
    needs_gradient = aniso(s) .or. switched(s) .or. (s%cfg%visc%balsara .and. s%cfg%phys%viscosity /= 'none')
  end function needs_gradient

  subroutine report_bad_energy(s, ierr)
    type(state_t), intent(in) :: s
    integer, intent(out) :: ierr
    integer :: i
    character(len=msg_len) :: text
    do i = 1, s%gas%n
      if (.not. (s%gas%uf(i) > 0.0_dp)) exit
    end do
    write(text, '(a,i0,a,es12.4e3,a)') ': gas particle id ', &
      s%gas%id(i), ': predicted internal energy u = ', s%gas%uf(i), ' is not positive (timestep too long?)'
    call state_error(s, step_context(s, .true.)//trim(text), s%gas%id(i), 'predicted internal energy', ierr, .true.)
  end subroutine report_bad_energy

  !> The smallest step allowed on the way to t_target: dt_min_fraction of the output
  !> interval that ends there (from the previous output time, or the start: 0, or a_start
  !> with expansion), in the integration variable (t, or tau).  0: no floor.
  real(dp) function dt_floor(s, t_target) result(floor)
    type(state_t), intent(in) :: s
    real(dp), intent(in) :: t_target
    real(dp) :: t_prev
    integer :: k
    t_prev = 0.0_dp
    if (expanding(s)) t_prev = s%cfg%time%a_start
    do k = 1, size(s%cfg%time%outputs)
      if (s%cfg%time%outputs(k) >= 0.0_dp .and. s%cfg%time%outputs(k) < t_target*(1.0_dp - 1e-12_dp)) &
        t_prev = max(t_prev, s%cfg%time%outputs(k))
    end do
    t_prev = min(t_prev, s%t)
    if (expanding(s)) then
      floor = s%cfg%time%dt_min_fraction*(eds_tau(t_target) - eds_tau(t_prev))
    else
      floor = s%cfg%time%dt_min_fraction*(t_target - t_prev)
    end if
  end function dt_floor

  !> The global step: min over gas of the Courant step (with the viscous signal speed)
  !> and the force step, over dark matter of the force step with the PM cell size, and
  !> the expansion step Delta ln a <= dlna_max (PHYSICS.md §1.5).  With expansion the
  !> step is in tau and the forces are |dp/dtau| = |A + a g~|.  With reflecting walls a
  !> particle moving toward the wall of an axis at speed v_n at distance d also
  !> limits the step to cfl max(d, h)/v_n: the wall is a boundary no signal speed sees,
  !> and cold gas flowing into it must not cross the boundary layer in one step.
  !> s%dt_criterion and s%dt_particle record what set the step (on every rank).
  real(dp) function compute_timestep(s) result(dt)
    type(state_t), intent(inout) :: s
    integer :: i, d, crit, who
    real(dp) :: signal, amag, alpha, beta, dt_i, h, rate, a, dist, vn, pair(2), best(2)
    logical :: gravity
    integer, parameter :: C_COURANT = 1, C_FORCE = 2, C_TENSOR = 3, C_WALL = 4, C_DM_FORCE = 5, &
                          C_EXPANSION = 6
    character(len=name_len), parameter :: names(6) = [character(len=name_len) :: 'courant', 'force', &
      'tensor', 'wall', 'dark-matter force', 'expansion']
    integer(i8) :: id
    integer :: e
    call timer_start(s%timers, PH_TIMESTEP)
    gravity = s%cfg%phys%gravity /= 'none'
    a = 1.0_dp
    if (expanding(s)) a = s%t
    alpha = 0.0_dp
    beta = 0.0_dp
    if (s%cfg%phys%viscosity /= 'none') then
      alpha = s%cfg%visc%alpha
      beta = s%cfg%visc%beta
    end if
    dt = huge(1.0_dp)
    crit = 0
    who = 0
    do i = 1, s%gas%n
      h = s%gas%h(i)
      if (aniso(s)) h = s%gas%h_lo(i)      ! the shortest axis sets the step
      signal = s%gas%cs(i) + 1.2_dp*(alpha*s%gas%cs(i) + beta*s%gas%mu_max(i))
      call take(s%cfg%time%cfl*h/signal, C_COURANT, i)
      if (gravity) then
        amag = sqrt(sum((s%gas%acc(:, i) + a*s%gas%gacc(:, i))**2))
      else
        amag = sqrt(sum(s%gas%acc(:, i)**2))
      end if
      if (amag > 0.0_dp) call take(s%cfg%time%force_coeff*sqrt(h/amag), C_FORCE, i)
      if (aniso(s)) then                  ! no axis changes by more than ~C_H per step
        rate = max_strain_rate(s%cfg%ndim, s%gas%sigma(:, :, i))
        if (rate > 0.0_dp) call take(s%cfg%asph%tensor_coeff/rate, C_TENSOR, i)
      end if
      if (.not. s%cfg%box%periodic) then
        do d = 1, s%cfg%ndim              ! the wall it moves toward: x = 0 or x = L
          vn = abs(s%gas%v(d, i))
          dist = merge(s%gas%x(d, i), s%cfg%box%size(d) - s%gas%x(d, i), s%gas%v(d, i) < 0.0_dp)
          if (vn > 0.0_dp) call take(s%cfg%time%cfl*max(dist, h)/vn, C_WALL, i)
        end do
      end if
    end do
    if (gravity) then
      do i = 1, s%dm%n
        amag = a*sqrt(sum(s%dm%acc(:, i)**2))
        if (amag > 0.0_dp) call take(s%cfg%time%force_coeff*sqrt(s%grav%cell/amag), C_DM_FORCE, -i)
      end do
    end if
    if (expanding(s)) call take(s%cfg%cosmo%dlna_max/s%hubble_tau, C_EXPANSION, 0)
    id = -1
    if (who > 0) id = s%gas%id(who)
    if (who < 0) id = s%dm%id(-who)
    if (s%dom%nranks > 1) then          ! the rank with the smallest step names what set it
      pair = [dt, real(s%dom%rank, dp)]
      call MPI_Allreduce(pair, best, 1, MPI_2DOUBLE_PRECISION, MPI_MINLOC, s%dom%comm, e)
      dt = best(1)
      call MPI_Bcast(crit, 1, MPI_INTEGER, nint(best(2)), s%dom%comm, e)
      call MPI_Bcast(id, 1, MPI_INTEGER8, nint(best(2)), s%dom%comm, e)
    end if
    s%dt_criterion = ''
    if (crit > 0) s%dt_criterion = names(crit)
    s%dt_particle = id
    call timer_stop(s%timers, PH_TIMESTEP)
  contains
    subroutine take(dt_c, c, k)
      real(dp), intent(in) :: dt_c
      integer, intent(in) :: c, k
      if (dt_c < dt) then
        dt = dt_c
        crit = c
        who = k
      end if
    end subroutine take
  end function compute_timestep
end module asph_integrator
