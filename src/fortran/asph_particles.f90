!> The particle store: gas (PartType0) and dark matter (PartType1), index last.
!>
!> Only what the scene's physics needs is allocated: gas arrays exist only when the run
!> has hydro, the ASPH metric only for `hydro = 'asph'`, dark-matter arrays only with
!> `dark_matter = .true.`.
module asph_particles
  use asph_kinds, only: dp, i8
  implicit none
  private
  public :: gas_t, dm_t, allocate_gas, allocate_gas_extras, release_gas, allocate_dm, release_dm

  type :: gas_t
    integer :: n = 0
    integer(i8), allocatable :: id(:)
    real(dp), allocatable :: x(:, :)     !< comoving position (ndim, n)
    real(dp), allocatable :: v(:, :)     !< velocity; canonical momentum p = a^2 dx/dt with expansion
    real(dp), allocatable :: m(:)        !< mass
    real(dp), allocatable :: u(:)        !< specific internal energy (u~ with expansion)
    real(dp), allocatable :: rho(:)      !< density by summation (PHYSICS.md §2.3)
    real(dp), allocatable :: h(:)        !< smoothing length (SPH); ASPH: geometric mean axis
    real(dp), allocatable :: acc(:, :)   !< dv/dt of the last force evaluation
    real(dp), allocatable :: dudt(:)     !< du/dt of the last force evaluation
    real(dp), allocatable :: divv(:)     !< SPH estimate of div v (h prediction)
    real(dp), allocatable :: pres(:)     !< pressure of the last force evaluation
    real(dp), allocatable :: cs(:)       !< sound speed of the last force evaluation
    real(dp), allocatable :: mu_max(:)   !< largest viscous mu of the particle's pairs (Courant)
    real(dp), allocatable :: visc_on(:)  !< viscosity switch state, 1 on / 0 off
    ! Allocated only when the physics needs them (allocate_gas_extras):
    real(dp), allocatable :: metric(:, :, :) !< ASPH: kernel metric M_i, |eta|^2 = x^T M x (PHYSICS.md §3.1)
    real(dp), allocatable :: gmap(:, :, :)   !< ASPH: G_i = M_i^(1/2), eta = G x (derived from metric)
    real(dp), allocatable :: h_lo(:)         !< ASPH: shortest principal smoothing length
    real(dp), allocatable :: h_hi(:)         !< ASPH: longest principal smoothing length
    real(dp), allocatable :: sigma(:, :, :)  !< velocity gradient dv^a/dx^b (ASPH, shock tracking, Balsara)
    integer, allocatable :: visc_hold(:)     !< shock tracking: steps the switch stays on
    real(dp), allocatable :: approach(:)     !< shock tracking: 1 if a pair would cross within a step
    real(dp), allocatable :: psi(:, :, :)    !< ASPH ideal-H: second moments of neighbour directions
  end type gas_t

  type :: dm_t
    integer :: n = 0
    integer(i8), allocatable :: id(:)
    real(dp), allocatable :: x(:, :), v(:, :), m(:), acc(:, :)
  end type dm_t

contains

  subroutine allocate_gas(gas, ndim, n)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim, n
    call release_gas(gas)
    gas%n = n
    allocate(gas%id(n), gas%x(ndim, n), gas%v(ndim, n), gas%m(n), gas%u(n), gas%rho(n), &
             gas%h(n), gas%acc(ndim, n), gas%dudt(n), gas%divv(n), gas%pres(n), gas%cs(n), &
             gas%mu_max(n), gas%visc_on(n))
    gas%acc = 0.0_dp
    gas%dudt = 0.0_dp
    gas%divv = 0.0_dp
    gas%rho = 0.0_dp
    gas%pres = 0.0_dp
    gas%cs = 0.0_dp
    gas%mu_max = 0.0_dp
    gas%visc_on = 0.0_dp
  end subroutine allocate_gas

  !> The arrays only some physics needs: the ASPH tensors, the velocity gradient, the
  !> shock-tracking state.
  subroutine allocate_gas_extras(gas, ndim, tensors, gradient, switch, moments)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim
    logical, intent(in) :: tensors, gradient, switch, moments
    integer :: n
    n = gas%n
    if (tensors .and. .not. allocated(gas%metric)) then
      allocate(gas%metric(ndim, ndim, n), gas%gmap(ndim, ndim, n), gas%h_lo(n), gas%h_hi(n))
    end if
    if (gradient .and. .not. allocated(gas%sigma)) then
      allocate(gas%sigma(ndim, ndim, n))
      gas%sigma = 0.0_dp
    end if
    if (switch .and. .not. allocated(gas%visc_hold)) then
      allocate(gas%visc_hold(n), gas%approach(n))
      gas%visc_hold = 0
      gas%approach = 0.0_dp
    end if
    if (moments .and. .not. allocated(gas%psi)) then
      allocate(gas%psi(ndim, ndim, n))
      gas%psi = 0.0_dp
    end if
  end subroutine allocate_gas_extras

  subroutine release_gas(gas)
    type(gas_t), intent(inout) :: gas
    if (allocated(gas%id)) deallocate(gas%id, gas%x, gas%v, gas%m, gas%u, gas%rho, gas%h, &
                                      gas%acc, gas%dudt, gas%divv, gas%pres, gas%cs, &
                                      gas%mu_max, gas%visc_on)
    if (allocated(gas%metric)) deallocate(gas%metric, gas%gmap, gas%h_lo, gas%h_hi)
    if (allocated(gas%sigma)) deallocate(gas%sigma)
    if (allocated(gas%visc_hold)) deallocate(gas%visc_hold, gas%approach)
    if (allocated(gas%psi)) deallocate(gas%psi)
    gas%n = 0
  end subroutine release_gas

  subroutine allocate_dm(dm, ndim, n)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: ndim, n
    call release_dm(dm)
    dm%n = n
    allocate(dm%id(n), dm%x(ndim, n), dm%v(ndim, n), dm%m(n), dm%acc(ndim, n))
    dm%acc = 0.0_dp
  end subroutine allocate_dm

  subroutine release_dm(dm)
    type(dm_t), intent(inout) :: dm
    if (allocated(dm%id)) deallocate(dm%id, dm%x, dm%v, dm%m, dm%acc)
    dm%n = 0
  end subroutine release_dm
end module asph_particles
