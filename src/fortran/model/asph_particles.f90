!> The particle store: gas (PartType0) and dark matter (PartType1), index last.
!>
!> Only what the scene's physics needs is allocated: gas arrays exist only when the run
!> has hydro, the ASPH metric only for `hydro = 'asph'`, dark-matter arrays only with
!> `dark_matter = .true.`.
module asph_particles
  use asph_kinds, only: dp, i8
  implicit none
  private
  public :: gas_t, dm_t, allocate_gas, allocate_gas_extras, release_gas, allocate_dm, release_dm, &
            resize_gas, resize_dm, allocate_gas_like, allocate_bins

  type :: gas_t
    integer :: n = 0                     !< particles owned by this rank (1..n)
    integer :: n_ghost = 0               !< halo copies after them (n+1..n+n_ghost)
    integer(i8), allocatable :: seq(:)   !< place in the loaded set (1-based)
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
    real(dp), allocatable :: vf(:, :)    !< the velocity the forces see (KDK: predicted to the step's end)
    real(dp), allocatable :: uf(:)       !< the internal energy the forces see
    ! Allocated only when the physics needs them (allocate_gas_extras):
    real(dp), allocatable :: metric(:, :, :) !< ASPH: kernel metric M_i, |eta|^2 = x^T M x (PHYSICS.md §3.1)
    real(dp), allocatable :: gmap(:, :, :)   !< ASPH: G_i = M_i^(1/2), eta = G x (derived from metric)
    real(dp), allocatable :: h_lo(:)         !< ASPH: shortest principal smoothing length
    real(dp), allocatable :: h_hi(:)         !< ASPH: longest principal smoothing length
    real(dp), allocatable :: sigma(:, :, :)  !< velocity gradient dv^a/dx^b (ASPH, shock tracking, Balsara)
    integer, allocatable :: visc_hold(:)     !< shock tracking: steps the switch stays on
    real(dp), allocatable :: approach(:)     !< shock tracking: 1 if a pair would cross within a step
    real(dp), allocatable :: psi(:, :, :)    !< ASPH ideal-H: second moments of neighbour directions
    real(dp), allocatable :: gacc(:, :)      !< gravity: g~ of the last PM evaluation
    ! timestep = 'bins' only (asph_timebins): the particle's bin and its step [ti_beg, ti_end]
    ! on the integer timeline of the current block
    integer, allocatable :: tbin(:)
    integer(i8), allocatable :: ti_beg(:), ti_end(:)
  end type gas_t

  type :: dm_t
    integer :: n = 0
    integer(i8), allocatable :: seq(:)
    integer(i8), allocatable :: id(:)
    real(dp), allocatable :: x(:, :), v(:, :), m(:), acc(:, :)
    integer, allocatable :: tbin(:)                    !< timestep = 'bins' only, as for gas
    integer(i8), allocatable :: ti_beg(:), ti_end(:)
  end type dm_t

contains

  subroutine allocate_gas(gas, ndim, n)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim, n
    integer :: i
    call release_gas(gas)
    gas%n = n
    gas%n_ghost = 0
    allocate(gas%seq(n), gas%id(n), gas%x(ndim, n), gas%v(ndim, n), gas%m(n), gas%u(n), gas%rho(n), &
             gas%h(n), gas%acc(ndim, n), gas%dudt(n), gas%divv(n), gas%pres(n), gas%cs(n), &
             gas%mu_max(n), gas%visc_on(n), gas%vf(ndim, n), gas%uf(n))
    gas%seq = [(int(i, i8), i = 1, n)]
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
  subroutine allocate_gas_extras(gas, ndim, tensors, gradient, switch, moments, gravity)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim
    logical, intent(in) :: tensors, gradient, switch, moments
    logical, intent(in), optional :: gravity
    integer :: n
    n = size(gas%m)
    if (present(gravity)) then
      if (gravity .and. .not. allocated(gas%gacc)) then
        allocate(gas%gacc(ndim, n))
        gas%gacc = 0.0_dp
      end if
    end if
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
    if (allocated(gas%id)) deallocate(gas%seq, gas%id, gas%x, gas%v, gas%m, gas%u, gas%rho, gas%h, &
                                      gas%acc, gas%dudt, gas%divv, gas%pres, gas%cs, &
                                      gas%mu_max, gas%visc_on, gas%vf, gas%uf)
    if (allocated(gas%gacc)) deallocate(gas%gacc)
    if (allocated(gas%metric)) deallocate(gas%metric, gas%gmap, gas%h_lo, gas%h_hi)
    if (allocated(gas%sigma)) deallocate(gas%sigma)
    if (allocated(gas%visc_hold)) deallocate(gas%visc_hold, gas%approach)
    if (allocated(gas%psi)) deallocate(gas%psi)
    if (allocated(gas%tbin)) deallocate(gas%tbin, gas%ti_beg, gas%ti_end)
    gas%n = 0
    gas%n_ghost = 0
  end subroutine release_gas

  !> A store with the same arrays allocated as `src` (contents zero), for n particles.
  subroutine allocate_gas_like(dst, src, ndim, n)
    type(gas_t), intent(inout) :: dst
    type(gas_t), intent(in) :: src
    integer, intent(in) :: ndim, n
    call allocate_gas(dst, ndim, n)
    call allocate_gas_extras(dst, ndim, allocated(src%metric), allocated(src%sigma), &
                             allocated(src%visc_hold), allocated(src%psi), allocated(src%gacc))
    if (allocated(src%tbin)) call allocate_bins(n, dst%tbin, dst%ti_beg, dst%ti_end)
    if (allocated(dst%metric)) then
      dst%metric = 0.0_dp
      dst%gmap = 0.0_dp
      dst%h_lo = 0.0_dp
      dst%h_hi = 0.0_dp
    end if
  end subroutine allocate_gas_like

  !> Every allocated array to n_own + n_ghost entries, keeping the leading ones.
  subroutine resize_gas(gas, n_own, n_ghost)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: n_own, n_ghost
    integer :: n
    n = n_own + n_ghost
    call grow_i8(gas%seq, n)
    call grow_i8(gas%id, n)
    call grow2(gas%x, n)
    call grow2(gas%v, n)
    call grow1(gas%m, n)
    call grow1(gas%u, n)
    call grow1(gas%rho, n)
    call grow1(gas%h, n)
    call grow2(gas%acc, n)
    call grow1(gas%dudt, n)
    call grow1(gas%divv, n)
    call grow1(gas%pres, n)
    call grow1(gas%cs, n)
    call grow1(gas%mu_max, n)
    call grow1(gas%visc_on, n)
    call grow2(gas%vf, n)
    call grow1(gas%uf, n)
    if (allocated(gas%metric)) then
      call grow3(gas%metric, n)
      call grow3(gas%gmap, n)
      call grow1(gas%h_lo, n)
      call grow1(gas%h_hi, n)
    end if
    if (allocated(gas%sigma)) call grow3(gas%sigma, n)
    if (allocated(gas%visc_hold)) then
      call grow_int(gas%visc_hold, n)
      call grow1(gas%approach, n)
    end if
    if (allocated(gas%psi)) call grow3(gas%psi, n)
    if (allocated(gas%gacc)) call grow2(gas%gacc, n)
    if (allocated(gas%tbin)) then
      call grow_int(gas%tbin, n)
      call grow_i8(gas%ti_beg, n)
      call grow_i8(gas%ti_end, n)
    end if
    gas%n = n_own
    gas%n_ghost = n_ghost
  end subroutine resize_gas

  subroutine resize_dm(dm, n)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: n
    call grow_i8(dm%seq, n)
    call grow_i8(dm%id, n)
    call grow2(dm%x, n)
    call grow2(dm%v, n)
    call grow1(dm%m, n)
    call grow2(dm%acc, n)
    if (allocated(dm%tbin)) then
      call grow_int(dm%tbin, n)
      call grow_i8(dm%ti_beg, n)
      call grow_i8(dm%ti_end, n)
    end if
    dm%n = n
  end subroutine resize_dm

  ! resize the last (particle) dimension to n, keeping the leading entries, zero-filling the rest
  subroutine grow1(a, n)
    real(dp), allocatable, intent(inout) :: a(:)
    integer, intent(in) :: n
    real(dp), allocatable :: t(:)
    integer :: k
    if (size(a) == n) return
    allocate(t(n))
    t = 0.0_dp
    k = min(n, size(a))
    t(1:k) = a(1:k)
    call move_alloc(t, a)
  end subroutine grow1

  subroutine grow2(a, n)
    real(dp), allocatable, intent(inout) :: a(:, :)
    integer, intent(in) :: n
    real(dp), allocatable :: t(:, :)
    integer :: k
    if (size(a, 2) == n) return
    allocate(t(size(a, 1), n))
    t = 0.0_dp
    k = min(n, size(a, 2))
    t(:, 1:k) = a(:, 1:k)
    call move_alloc(t, a)
  end subroutine grow2

  subroutine grow3(a, n)
    real(dp), allocatable, intent(inout) :: a(:, :, :)
    integer, intent(in) :: n
    real(dp), allocatable :: t(:, :, :)
    integer :: k
    if (size(a, 3) == n) return
    allocate(t(size(a, 1), size(a, 2), n))
    t = 0.0_dp
    k = min(n, size(a, 3))
    t(:, :, 1:k) = a(:, :, 1:k)
    call move_alloc(t, a)
  end subroutine grow3

  subroutine grow_i8(a, n)
    integer(i8), allocatable, intent(inout) :: a(:)
    integer, intent(in) :: n
    integer(i8), allocatable :: t(:)
    integer :: k
    if (size(a) == n) return
    allocate(t(n))
    t = 0
    k = min(n, size(a))
    t(1:k) = a(1:k)
    call move_alloc(t, a)
  end subroutine grow_i8

  subroutine grow_int(a, n)
    integer, allocatable, intent(inout) :: a(:)
    integer, intent(in) :: n
    integer, allocatable :: t(:)
    integer :: k
    if (size(a) == n) return
    allocate(t(n))
    t = 0
    k = min(n, size(a))
    t(1:k) = a(1:k)
    call move_alloc(t, a)
  end subroutine grow_int

  !> The bin arrays of n particles (timestep = 'bins'): bin 0, no step yet.
  subroutine allocate_bins(n, tbin, ti_beg, ti_end)
    integer, intent(in) :: n
    integer, allocatable, intent(inout) :: tbin(:)
    integer(i8), allocatable, intent(inout) :: ti_beg(:), ti_end(:)
    if (allocated(tbin)) deallocate(tbin, ti_beg, ti_end)
    allocate(tbin(n), ti_beg(n), ti_end(n))
    tbin = 0
    ti_beg = 0
    ti_end = 0
  end subroutine allocate_bins

  subroutine allocate_dm(dm, ndim, n)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: ndim, n
    integer :: i
    call release_dm(dm)
    dm%n = n
    allocate(dm%seq(n), dm%id(n), dm%x(ndim, n), dm%v(ndim, n), dm%m(n), dm%acc(ndim, n))
    dm%seq = [(int(i, i8), i = 1, n)]
    dm%acc = 0.0_dp
  end subroutine allocate_dm

  subroutine release_dm(dm)
    type(dm_t), intent(inout) :: dm
    if (allocated(dm%id)) deallocate(dm%seq, dm%id, dm%x, dm%v, dm%m, dm%acc)
    if (allocated(dm%tbin)) deallocate(dm%tbin, dm%ti_beg, dm%ti_end)
    dm%n = 0
  end subroutine release_dm
end module asph_particles
