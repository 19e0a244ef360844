!> Self-gravity of gas and dark matter through the PM solver (PHYSICS.md §9.4).
!>
!> The particles are replicated on every rank (asph_domain).  At each force evaluation
!> rank r hands its block [lo, hi] of the concatenated gas + dark-matter arrays to
!> asph_pm, which routes the particles to the owners of the FFTW-MPI slabs
!> (MPI_Alltoallv) and back; the blocks of accelerations are zero-filled elsewhere and
!> summed over the ranks, so every rank holds all accelerations g~ = -grad Phi~.
!> Exists (a mesh, FFTW plans) only when the scene has gravity = 'pm'.  In 1D,
!> gravity = 'sheets' is the exact periodic sheet gravity of asph_sheets instead (no mesh).
module asph_gravity
  use asph_kinds, only: dp, i8
  use asph_errors, only: ERR_INTERNAL, raise_error
  use asph_domain, only: domain_t, block_range, sum_across
  use asph_particles, only: gas_t, dm_t
  use asph_pm, only: pm_t, pm_params_t, pm_create, pm_destroy, pm_accelerations
  use asph_sheets, only: sheet_accelerations
  implicit none
  private
  public :: gravity_t, gravity_start, gravity_accelerations, gravity_release

  type :: gravity_t
    type(pm_t) :: pm
    real(dp), allocatable :: gas_acc(:, :)  !< g~ at the gas particles (ndim, ngas)
    real(dp), allocatable :: x(:, :), m(:), acc(:, :)   !< gas + dark matter, reused each evaluation
    real(dp) :: cell = 0.0_dp               !< PM cell size (the DM force criterion, §1.5)
    integer(i8) :: evaluations = 0          !< force evaluations since gravity_start
    logical :: sheets = .false.             !< 1D exact sheet gravity instead of the PM
    real(dp) :: box = 0.0_dp                !< the box side (sheets)
  end type gravity_t

contains

  !> Create the mesh and the plans (collective over dom).  box_side: the cubic box.
  !> sheets (1D): no mesh; the force criterion's length is the mean sheet spacing.
  subroutine gravity_start(grav, params, ndim, box_side, ngas, dom, ierr, sheets, nsheets)
    type(gravity_t), intent(inout) :: grav
    type(pm_params_t), intent(in) :: params
    integer, intent(in) :: ndim, ngas
    real(dp), intent(in) :: box_side
    type(domain_t), intent(in) :: dom
    integer, intent(out) :: ierr
    logical, intent(in), optional :: sheets
    integer, intent(in), optional :: nsheets
    call gravity_release(grav)
    ierr = 0
    grav%sheets = .false.
    if (present(sheets)) grav%sheets = sheets
    grav%box = box_side
    if (grav%sheets) then
      grav%cell = box_side/real(max(1, nsheets), dp)
    else
      call pm_create(grav%pm, ndim, params%n_mesh, box_side, dom, ierr, params%gradient_order)
      if (ierr /= 0) return
      grav%cell = box_side/real(params%n_mesh, dp)
    end if
    allocate(grav%gas_acc(ndim, ngas))
    grav%gas_acc = 0.0_dp
  end subroutine gravity_start

  !> g~ at every gas particle (grav%gas_acc) and dark-matter particle (dm%acc).  Collective.
  subroutine gravity_accelerations(grav, dom, ndim, gas, dm, ierr)
    type(gravity_t), intent(inout) :: grav
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: ndim
    type(gas_t), intent(in) :: gas
    type(dm_t), intent(inout) :: dm
    integer, intent(out) :: ierr
    integer :: ng, ntot, lo, hi
    ierr = 0
    if (.not. (grav%pm%ready .or. grav%sheets)) then
      call raise_error(ERR_INTERNAL, 'gravity_accelerations: gravity was not started', ierr)
      return
    end if
    ng = gas%n
    ntot = ng + dm%n
    if (allocated(grav%m)) then
      if (size(grav%m) /= ntot) deallocate(grav%x, grav%m, grav%acc)
    end if
    if (.not. allocated(grav%m)) allocate(grav%x(ndim, ntot), grav%m(ntot), grav%acc(ndim, ntot))
    associate (x => grav%x, m => grav%m, acc => grav%acc)
      if (ng > 0) then
        x(:, 1:ng) = gas%x(1:ndim, :)
        m(1:ng) = gas%m
      end if
      if (dm%n > 0) then
        x(:, ng + 1:ntot) = dm%x(1:ndim, :)
        m(ng + 1:ntot) = dm%m
      end if
      if (grav%sheets) then      ! O(N log N) on every rank: the same answer everywhere
        call sheet_accelerations(x(1, :), m, grav%box, acc(1, :))
      else
        call block_range(dom, ntot, lo, hi)
        acc = 0.0_dp
        call pm_accelerations(grav%pm, x(:, lo:hi), m(lo:hi), acc(:, lo:hi), ierr)
        if (ierr /= 0) return
        call sum_across(dom, acc)
      end if
      if (ng > 0) grav%gas_acc = acc(:, 1:ng)
      if (dm%n > 0) dm%acc = acc(:, ng + 1:ntot)
    end associate
    grav%evaluations = grav%evaluations + 1
  end subroutine gravity_accelerations

  subroutine gravity_release(grav)
    type(gravity_t), intent(inout) :: grav
    if (grav%pm%ready) call pm_destroy(grav%pm)
    if (allocated(grav%gas_acc)) deallocate(grav%gas_acc)
    if (allocated(grav%m)) deallocate(grav%x, grav%m, grav%acc)
    grav%cell = 0.0_dp
    grav%evaluations = 0
  end subroutine gravity_release
end module asph_gravity
