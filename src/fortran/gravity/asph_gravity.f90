!> Self-gravity of gas and dark matter through the PM solver (PHYSICS.md §9.4).
!>
!> Each rank hands its own gas and dark matter (slab decomposition, asph_domain) to asph_pm,
!> whose slabs are the same: a particle deposits into its own rank's planes except at the
!> upper slab edge, where asph_pm routes it to the neighbour as well.  The accelerations
!> g~ = -grad Phi~ land in gas%gacc and dm%acc of the own particles.
!> Exists (a mesh, FFTW plans) only when the scene has gravity = 'pm'.  In 1D,
!> gravity = 'sheets' is the exact periodic sheet gravity of asph_sheets instead (no mesh).
module asph_gravity
  use asph_kinds, only: dp, i8
  use asph_errors, only: ERR_INTERNAL, raise_error
  use asph_domain, only: domain_t, allgather_reals
  use asph_particles, only: gas_t, dm_t
  use asph_pm_options, only: pm_params_t
  use asph_pm, only: pm_t, pm_create, pm_destroy, pm_accelerations
  use asph_sheets, only: sheet_accelerations
  implicit none
  private
  public :: gravity_t, gravity_start, gravity_accelerations, gravity_release, gravity_mesh_layout

  type :: gravity_t
    type(pm_t) :: pm
    real(dp), allocatable :: x(:, :), m(:), acc(:, :)   !< gas + dark matter, reused each evaluation
    real(dp) :: cell = 0.0_dp               !< PM cell size (the DM force criterion, §1.5)
    integer(i8) :: evaluations = 0          !< force evaluations since gravity_start
    logical :: sheets = .false.             !< 1D exact sheet gravity instead of the PM
    real(dp) :: box = 0.0_dp                !< the box side (sheets)
    !> timestep = 'bins' with long_range = 'step' (docs/timebins.md): the long-range step
    !> [lr_beg, lr_end] on the block's timeline (ticks) and its bin; the solve is at its ends.
    integer :: lr_bin = 0
    integer(i8) :: lr_beg = 0, lr_end = 0
  end type gravity_t

contains

  !> Create the mesh and the plans (collective over dom).  box_side: the cubic box.
  !> sheets (1D): no mesh; the force criterion's length is the mean sheet spacing.
  subroutine gravity_start(grav, params, ndim, box_side, dom, ierr, sheets, nsheets)
    type(gravity_t), intent(inout) :: grav
    type(pm_params_t), intent(in) :: params
    integer, intent(in) :: ndim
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
      call pm_create(grav%pm, ndim, params%n_mesh, box_side, dom, ierr, params%gradient_order, &
                     assignment=trim(params%assignment))
      if (ierr /= 0) return
      grav%cell = box_side/real(params%n_mesh, dp)
    end if
  end subroutine gravity_start

  !> g~ at this rank's gas (gas%gacc) and dark-matter particles (dm%acc).  Collective.
  subroutine gravity_accelerations(grav, dom, ndim, gas, dm, ierr)
    type(gravity_t), intent(inout) :: grav
    type(domain_t), intent(in) :: dom
    integer, intent(in) :: ndim
    type(gas_t), intent(inout) :: gas
    type(dm_t), intent(inout) :: dm
    integer, intent(out) :: ierr
    integer :: ng, ntot, offset
    real(dp), allocatable :: x_all(:), m_all(:), acc_all(:)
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
        x(:, 1:ng) = gas%x(1:ndim, 1:ng)
        m(1:ng) = gas%m(1:ng)
      end if
      if (dm%n > 0) then
        x(:, ng + 1:ntot) = dm%x(1:ndim, :)
        m(ng + 1:ntot) = dm%m
      end if
      if (grav%sheets) then      ! O(N log N) over all sheets on every rank, then our own
        call allgather_reals(dom, x(1, :), x_all, offset)
        call allgather_reals(dom, m, m_all, offset)
        allocate(acc_all(size(x_all)))
        call sheet_accelerations(x_all, m_all, grav%box, acc_all)
        acc(1, :) = acc_all(offset + 1:offset + ntot)
      else
        call pm_accelerations(grav%pm, x, m, acc, ierr)
        if (ierr /= 0) return
      end if
      if (ng > 0) gas%gacc(:, 1:ng) = acc(:, 1:ng)
      if (dm%n > 0) dm%acc = acc(:, ng + 1:ntot)
    end associate
    grav%evaluations = grav%evaluations + 1
  end subroutine gravity_accelerations

  !> What the decomposition takes from the solver: `cells`, the mesh points per axis (0 with
  !> no mesh), which the particles' cell order follows; and with a mesh distributed over the
  !> ranks (PM in 2D and 3D: FFTW-MPI slabs) `planes(0:nranks-1)`, each rank's first mesh
  !> plane along the slab axis, so that a rank's particles deposit into its own planes
  !> (PHYSICS.md §9.5).  `planes` stays unallocated when the slabs are the engine's choice.
  subroutine gravity_mesh_layout(grav, cells, planes)
    type(gravity_t), intent(in) :: grav
    integer, intent(out) :: cells
    integer, allocatable, intent(out) :: planes(:)
    cells = 0
    if (.not. grav%pm%ready) return
    cells = grav%pm%n
    if (grav%pm%distributed) planes = grav%pm%start_all
  end subroutine gravity_mesh_layout

  subroutine gravity_release(grav)
    type(gravity_t), intent(inout) :: grav
    if (grav%pm%ready) call pm_destroy(grav%pm)
    if (allocated(grav%m)) deallocate(grav%x, grav%m, grav%acc)
    grav%cell = 0.0_dp
    grav%evaluations = 0
  end subroutine gravity_release
end module asph_gravity
