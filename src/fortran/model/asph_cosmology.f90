!> The Einstein-de Sitter background (namelist group `&cosmology`): superconformal time,
!> the exact drift and kick factors of the comoving KDK, the expansion timestep, and the
!> code units of PHYSICS.md §1.6 with their conversion to physical units.
!>
!> Code units: comoving length L = box = 1, time 1/H0 (H0 = 1), mean total comoving
!> density 1, hence 4 pi G = 3/2 (Omega_0 = 1).  Closed forms (§1.1, §1.4), H0 = 1:
!>   tau(a) = -2 a^(-1/2),  a(tau) = 4/tau^2,  d ln a/d tau = a^(1/2)
!>   F_drift(a1, a2)  = int dt/a^2 = tau(a2) - tau(a1) = 2 (a1^(-1/2) - a2^(-1/2))
!>   F_kick,g(a1, a2) = int dt/a   = 2 (a2^(1/2) - a1^(1/2))
!>   F_kick,h = F_drift (gamma = 5/3 only: 3 (gamma - 1) = 2)
!> The group's keys only convert code values to physical ones (Mpc, km/s, K, M_sun) and
!> split the mass between gas and dark matter; dlna_max is the expansion criterion (§1.5).
module asph_cosmology
  use asph_kinds, only: dp, pi, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: cosmology_params_t, read_cosmology_nml, write_cosmology_nml, eds_tau, eds_a, &
            eds_drift, eds_kick, eds_hubble_tau, code_units_t, code_units

  !> Physical constants (cgs).  asph/units.py holds the same numbers: both snapshot writers
  !> must write the same /Units.
  real(dp), parameter, public :: mpc_cm = 3.0856775814913673e24_dp  !< 1 Mpc in cm (IAU)
  real(dp), parameter, public :: km_cm = 1.0e5_dp
  real(dp), parameter, public :: grav_cgs = 6.67430e-8_dp           !< G (CODATA 2018)
  real(dp), parameter, public :: proton_mass_g = 1.67262192369e-24_dp
  real(dp), parameter, public :: boltzmann_cgs = 1.380649e-16_dp
  real(dp), parameter, public :: solar_mass_g = 1.98847e33_dp

  type :: cosmology_params_t
    real(dp) :: box_mpc = 10.0_dp    !< comoving box side L in Mpc (physical units only)
    real(dp) :: hubble_h = 0.5_dp    !< H0 = 100 h km/s/Mpc (physical units only)
    real(dp) :: omega_b = 0.0_dp     !< gas share of Omega_0 = 1
    real(dp) :: omega_dm = 1.0_dp    !< dark-matter share of Omega_0 = 1
    real(dp) :: dlna_max = 0.02_dp   !< expansion criterion Delta ln a <= dlna_max (§1.5)
  end type cosmology_params_t

  !> Code units in cgs (GADGET's /Units): L = box, V = L H0, t = L/V = 1/H0,
  !> M = rho_crit,0 L^3 = 3 V^2 L/(8 pi G) (1D/2D: a particle's mass per unit area/length
  !> is m M/L^(3-D)), temperature T[K] = mu T_code temp_unit/a^2, T_code = (gamma-1) u~.
  type :: code_units_t
    real(dp) :: length_cm = 1.0_dp, mass_g = 1.0_dp, velocity_cm_s = 1.0_dp, time_s = 1.0_dp
    real(dp) :: temp_unit_k = 1.0_dp    !< (m_p/k_B) V^2
  end type code_units_t

contains

  subroutine read_cosmology_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(cosmology_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: box_mpc, hubble_h, omega_b, omega_dm, dlna_max
    integer :: ios
    character(len=msg_len) :: iom
    namelist /cosmology/ box_mpc, hubble_h, omega_b, omega_dm, dlna_max
    box_mpc = p%box_mpc
    hubble_h = p%hubble_h
    omega_b = p%omega_b
    omega_dm = p%omega_dm
    dlna_max = p%dlna_max
    ierr = 0
    rewind(unit)
    read(unit, nml=cosmology, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &cosmology: '//trim(iom), ierr)
      return
    end if
    if (.not. (box_mpc > 0.0_dp .and. hubble_h > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &cosmology: box_mpc and hubble_h must be positive', ierr)
      return
    end if
    if (.not. (omega_b >= 0.0_dp .and. omega_dm >= 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &cosmology: omega_b and omega_dm must not be negative', ierr)
      return
    end if
    if (.not. (dlna_max > 0.0_dp .and. dlna_max <= 0.5_dp)) then
      call raise_error(ERR_INPUT, 'scene group &cosmology: dlna_max must lie in (0, 0.5]', ierr)
      return
    end if
    p = cosmology_params_t(box_mpc, hubble_h, omega_b, omega_dm, dlna_max)
  end subroutine read_cosmology_nml

  subroutine write_cosmology_nml(unit, p)
    integer, intent(in) :: unit
    type(cosmology_params_t), intent(in) :: p
    real(dp) :: box_mpc, hubble_h, omega_b, omega_dm, dlna_max
    namelist /cosmology/ box_mpc, hubble_h, omega_b, omega_dm, dlna_max
    box_mpc = p%box_mpc
    hubble_h = p%hubble_h
    omega_b = p%omega_b
    omega_dm = p%omega_dm
    dlna_max = p%dlna_max
    write(unit, nml=cosmology)
  end subroutine write_cosmology_nml

  !> Superconformal time tau(a) = -2 a^(-1/2) (§1.1, H0 = 1).
  real(dp) elemental function eds_tau(a)
    real(dp), intent(in) :: a
    eds_tau = -2.0_dp/sqrt(a)
  end function eds_tau

  !> Scale factor a(tau) = 4/tau^2, tau < 0.
  real(dp) elemental function eds_a(tau)
    real(dp), intent(in) :: tau
    eds_a = 4.0_dp/(tau*tau)
  end function eds_a

  !> F_drift(a1, a2) = int_{a1}^{a2} dt/a^2 = 2 (a1^(-1/2) - a2^(-1/2))  (§1.4).
  real(dp) elemental function eds_drift(a1, a2)
    real(dp), intent(in) :: a1, a2
    eds_drift = 2.0_dp*(1.0_dp/sqrt(a1) - 1.0_dp/sqrt(a2))
  end function eds_drift

  !> F_kick,g(a1, a2) = int_{a1}^{a2} dt/a = int a dtau = 2 (a2^(1/2) - a1^(1/2))  (§1.4).
  real(dp) elemental function eds_kick(a1, a2)
    real(dp), intent(in) :: a1, a2
    eds_kick = 2.0_dp*(sqrt(a2) - sqrt(a1))
  end function eds_kick

  !> d ln a / d tau = H0 a^(1/2) (§1.1): the Hubble rate in superconformal time.
  real(dp) elemental function eds_hubble_tau(a)
    real(dp), intent(in) :: a
    eds_hubble_tau = sqrt(a)
  end function eds_hubble_tau

  !> The code units of §1.6 in cgs, for box_mpc and h.  The operations are written in the
  !> order asph/units.py uses, so both snapshot writers store the same doubles.
  type(code_units_t) function code_units(p) result(u)
    type(cosmology_params_t), intent(in) :: p
    u%length_cm = p%box_mpc*mpc_cm
    u%velocity_cm_s = p%box_mpc*100.0_dp*p%hubble_h*km_cm
    u%time_s = u%length_cm/u%velocity_cm_s
    u%mass_g = 3.0_dp*u%velocity_cm_s*u%velocity_cm_s*u%length_cm/(8.0_dp*pi*grav_cgs)
    u%temp_unit_k = proton_mass_g/boltzmann_cgs*u%velocity_cm_s*u%velocity_cm_s
  end function code_units
end module asph_cosmology
