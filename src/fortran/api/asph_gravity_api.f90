!> f2py-facing entry points for dark matter, gravity and the expanding background (the
!> rest of the engine's API is asph_api).  Plain c_double/c_int arrays; errors as ierr +
!> api_error_message.  No physics here.
module asph_gravity_api
  use, intrinsic :: iso_c_binding, only: c_double, c_int
  implicit none
  private
  public :: api_load_dm, api_get_dm, api_get_gravity, api_allocations, api_eds_factors, &
            api_code_units, api_cosmic_clock

contains

  !> Hand the dark-matter particles (PartType1) to the engine (copied).
  subroutine api_load_dm(ndim, n, x, v, m, ids, ierr)
    use asph_session, only: sim, session_unshare
    use asph_particles, only: allocate_dm
    use asph_errors, only: raise_error, ERR_INPUT
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(in) :: x(ndim, n), v(ndim, n), m(n)
    integer(8), intent(in) :: ids(n)
    integer(c_int), intent(out) :: ierr
    integer :: e
    ierr = 0
    if (.not. sim%cfg%phys%dark_matter) then
      call raise_error(ERR_INPUT, 'the scene has dark_matter = .false.: no dark-matter particles allowed', e)
      ierr = e
      return
    end if
    if (ndim /= sim%cfg%ndim) then
      call raise_error(ERR_INPUT, 'dark-matter positions have the wrong number of dimensions for the scene', e)
      ierr = e
      return
    end if
    if (n < 1) then
      call raise_error(ERR_INPUT, 'no dark-matter particles', e)
      ierr = e
      return
    end if
    call session_unshare()        ! a started run: everything back on every rank first
    call allocate_dm(sim%dm, ndim, n)
    sim%dm%x = x
    sim%dm%v = v
    sim%dm%m = m
    sim%dm%id = ids
    sim%forces_ready = .false.
  end subroutine api_load_dm

  !> Copy the dark-matter state out (n, ndim from api_counts); acc is g~ of the last force
  !> evaluation (zero without gravity).
  !> Collective once the run has started (every rank must call it).
  subroutine api_get_dm(ndim, n, x, v, m, acc, ids)
    use asph_session, only: session_dm
    use asph_particles, only: dm_t
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(out) :: x(ndim, n), v(ndim, n), m(n), acc(ndim, n)
    integer(8), intent(out) :: ids(n)
    type(dm_t) :: d
    call session_dm(d)
    x = d%x(:, 1:n)
    v = d%v(:, 1:n)
    m = d%m(1:n)
    acc = d%acc(:, 1:n)
    ids = d%id(1:n)
  end subroutine api_get_dm

  !> g~ at the gas particles of the last force evaluation (zero without gravity), in the
  !> loaded order.  Collective once the run has started.
  subroutine api_get_gravity(ndim, n, acc)
    use asph_session, only: session_gas
    use asph_particles, only: gas_t
    integer(c_int), intent(in) :: ndim, n
    real(c_double), intent(out) :: acc(ndim, n)
    type(gas_t) :: g
    acc = 0.0_c_double
    if (n == 0) return
    call session_gas(g)
    if (allocated(g%gacc)) acc = g%gacc(:, 1:n)
  end subroutine api_get_gravity

  !> What exists in the engine (1 yes, 0 no): gas arrays, dark-matter arrays, the PM mesh
  !> and FFTW plans, and the number of pair-list builds so far.
  subroutine api_allocations(gas, dm, pm, pair_builds)
    use asph_session, only: sim
    integer(c_int), intent(out) :: gas, dm, pm, pair_builds
    gas = merge(1, 0, allocated(sim%gas%x))
    dm = merge(1, 0, allocated(sim%dm%x))
    pm = merge(1, 0, sim%grav%pm%ready .or. allocated(sim%grav%pm%phi) .or. allocated(sim%gas%gacc))
    pair_builds = int(sim%pairs%builds, c_int)
  end subroutine api_allocations

  !> The engine's EdS formulas (asph_cosmology) at scale factors a1, a2, for tests against
  !> the independent reference: tau(a1), a(tau(a1)), F_drift, F_kick,g, d ln a/d tau at a1.
  subroutine api_eds_factors(a1, a2, tau1, a_back, drift, kick, hubble_tau)
    use asph_cosmology, only: eds_tau, eds_a, eds_drift, eds_kick, eds_hubble_tau
    real(c_double), intent(in) :: a1, a2
    real(c_double), intent(out) :: tau1, a_back, drift, kick, hubble_tau
    tau1 = eds_tau(a1)
    a_back = eds_a(tau1)
    drift = eds_drift(a1, a2)
    kick = eds_kick(a1, a2)
    hubble_tau = eds_hubble_tau(a1)
  end subroutine api_eds_factors

  !> The code units of the scene's &cosmology in cgs: length, mass, velocity, time, and
  !> the temperature unit (m_p/k_B) V^2 in K.
  subroutine api_code_units(length_cm, mass_g, velocity_cm_s, time_s, temp_unit_k)
    use asph_session, only: sim
    use asph_cosmology, only: code_units_t, code_units
    real(c_double), intent(out) :: length_cm, mass_g, velocity_cm_s, time_s, temp_unit_k
    type(code_units_t) :: u
    u = code_units(sim%cfg%cosmo)
    length_cm = u%length_cm
    mass_g = u%mass_g
    velocity_cm_s = u%velocity_cm_s
    time_s = u%time_s
    temp_unit_k = u%temp_unit_k
  end subroutine api_code_units

  !> The expansion clock of the state: superconformal time and d ln a / d tau.
  subroutine api_cosmic_clock(tau, hubble_tau)
    use asph_session, only: sim
    real(c_double), intent(out) :: tau, hubble_tau
    tau = sim%tau
    hubble_tau = sim%hubble_tau
  end subroutine api_cosmic_clock
end module asph_gravity_api
