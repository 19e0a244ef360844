!> The particle store: gas (PartType0) and dark matter (PartType1), index last.
!>
!> Every per-particle field is one row of a table (`gas_fields`, `dm_fields`): its name (the
!> gas_t/dm_t component), its components (1, ndim or ndim^2), its type, the physics that
!> allocates it (a predicate on the resolved &physics flags and a few options, NEED_*), its
!> snapshot dataset with units and description, and whether a checkpoint needs it.
!> Allocation, resize, release, the MPI records (asph_exchange), gathering, both snapshot
!> writers and the f2py getters loop over the table; the physics reads the named arrays
!> (`gas%rho(i)`).  Only what the scene's physics needs is allocated.  Adding a field
!> (DESIGN.md, "Per-particle fields: one table"): a component, a table row and a line in
!> gas_field_do, plus GAS_FIELDS in asph/snapshot.py when it is written to snapshots.
module asph_particles
  use, intrinsic :: iso_c_binding, only: c_loc, c_f_pointer
  use asph_kinds, only: dp, i8
  use asph_physics, only: physics_t
  implicit none
  private
  public :: gas_t, dm_t, allocate_gas, release_gas, allocate_dm, release_dm, &
            resize_gas, resize_dm, allocate_gas_like, allocate_dm_like, field_needs, &
            allocate_gas_fields, allocate_dm_fields, gas_view, dm_view, field_is_needed, &
            gas_field_allocated, dm_field_allocated, field_index, set_gas_field, set_dm_field

  !> What allocates a field (the predicate's index into field_needs' answer).
  integer, parameter, public :: NEED_ALWAYS = 1, NEED_ASPH = 2, NEED_VISCOUS = 3, NEED_SWITCH = 4, &
    NEED_GRADIENT = 5, NEED_IDEAL_H = 6, NEED_GRAVITY = 7, NEED_BINS = 8, NEED_DIVV = 9, N_NEEDS = 9
  character(len=10), parameter, public :: need_names(N_NEEDS) = [character(len=10) :: 'always', 'asph', &
    'viscous', 'switch', 'gradient', 'ideal_h', 'gravity', 'bins', 'divv']
  !> Components per particle: one, ndim (a vector), ndim x ndim (a tensor).
  integer, parameter, public :: COMP_ONE = 1, COMP_VEC = 2, COMP_TEN = 3
  !> Stored type: real(dp), default integer, integer(i8).
  integer, parameter, public :: KIND_REAL = 1, KIND_INT = 2, KIND_I8 = 3

  !> One per-particle field.  dims: unit exponents of (length, mass, time, current,
  !> temperature) of its snapshot dataset; a_exp + a_exp_gamma*gamma: the scale-factor
  !> exponent that makes it physical in a comoving run.
  type, public :: field_spec_t
    character(len=12) :: name = ''
    integer :: comps = COMP_ONE
    integer :: kind = KIND_REAL
    integer :: need = NEED_ALWAYS
    logical :: run_state = .true.     !< a checkpoint must hold it (a restart continues bit for bit)
    character(len=20) :: dataset = '' !< '' : not written to snapshots
    character(len=20) :: alias = ''   !< a second name of the dataset (SWIFT's plural, a hard link)
    integer :: dims(5) = 0
    real(dp) :: a_exp = 0.0_dp
    real(dp) :: a_exp_gamma = 0.0_dp
    character(len=240) :: description = ''
  end type field_spec_t

  !> A field's data as a 2-D view (words per particle, particles) of the named array,
  !> of the one pointer of its kind (gas_view, dm_view).
  type, public :: field_view_t
    integer :: kind = 0
    real(dp), pointer, contiguous :: r(:, :) => null()
    integer, pointer, contiguous :: i(:, :) => null()
    integer(i8), pointer, contiguous :: l(:, :) => null()
  end type field_view_t

  interface array_op
    module procedure array_op_r1, array_op_r2, array_op_r3, array_op_i1, array_op_l1
  end interface array_op

  integer, parameter :: OP_ALLOCATE = 1, OP_RELEASE = 2, OP_RESIZE = 3, OP_VIEW = 4
  character(len=*), parameter :: three = '; 3 columns, those beyond Header/Dimension are zero'
  integer, parameter :: L1(5) = [1, 0, 0, 0, 0], NODIM(5) = 0

  !> The gas fields, in record order (seq first, then x: asph_exchange's cell order reads them
  !> there).  Every field is run state today: gmap, h_lo and h_hi come from the metric's own
  !> eigen-decomposition (asph_htensor), which a recomputation would not reproduce bit for bit.
  type(field_spec_t), parameter, public :: gas_fields(*) = [ &
    field_spec_t('seq', COMP_ONE, KIND_I8, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'place in the loaded set (1-based)'), &
    field_spec_t('id', COMP_ONE, KIND_I8, NEED_ALWAYS, .true., 'ParticleIDs', '', NODIM, 0.0_dp, 0.0_dp, &
                 'Unique particle identifiers'), &
    field_spec_t('x', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., 'Coordinates', '', L1, 1.0_dp, 0.0_dp, &
                 'Comoving positions (proper in a static box)'//three), &
    field_spec_t('v', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., 'Velocities', '', [1, 0, -1, 0, 0], -1.0_dp, 0.0_dp, &
                 'Velocities dx/dt in a static box; in comoving runs the canonical momentum per unit mass '// &
                 'a^2 dx/dt'//three), &
    field_spec_t('vf', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'the velocity the forces see (KDK: predicted to the step''s end)'), &
    field_spec_t('acc', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'dv/dt of the last force evaluation'), &
    field_spec_t('m', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'Masses', '', [0, 1, 0, 0, 0], 0.0_dp, 0.0_dp, &
                 'Particle masses'), &
    field_spec_t('u', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'InternalEnergy', 'InternalEnergies', [2, 0, -2, 0, 0], -2.0_dp, &
                 0.0_dp, 'Specific internal energy u (comoving runs: a^2 times the proper value)'), &
    field_spec_t('uf', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'the internal energy the forces see'), &
    field_spec_t('rho', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'Density', 'Densities', [-3, 1, 0, 0, 0], -3.0_dp, 0.0_dp, &
                 'SPH density by kernel summation (comoving runs: a^3 times the proper value)'), &
    field_spec_t('h', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'SmoothingLength', '', L1, 1.0_dp, 0.0_dp, &
                 'asph''s smoothing length h of the Gaussian kernel exp(-r^2/h^2), truncated at 3h (ASPH: '// &
                 'geometric mean of the axes); not GADGET''s support radius'), &
    field_spec_t('dudt', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'du/dt of the last force evaluation'), &
    field_spec_t('divv', COMP_ONE, KIND_REAL, NEED_DIVV, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'SPH estimate of div v (SPH h prediction; time bins: inactive density prediction)'), &
    field_spec_t('pres', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'Pressure', 'Pressures', [-1, 1, -2, 0, 0], 0.0_dp, &
                 -3.0_dp, 'Pressure (gamma - 1) rho u of the last force evaluation (comoving runs: a^(3 gamma) '// &
                 'times the proper value)'), &
    field_spec_t('cs', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'sound speed of the last force evaluation'), &
    field_spec_t('mu_max', COMP_ONE, KIND_REAL, NEED_VISCOUS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'largest viscous mu of the particle''s pairs (Courant)'), &
    field_spec_t('visc_on', COMP_ONE, KIND_REAL, NEED_SWITCH, .true., 'ViscosityOn', '', NODIM, 0.0_dp, 0.0_dp, &
                 'Shock-tracking viscosity switch: 1 on, 0 off'), &
    field_spec_t('gacc', COMP_VEC, KIND_REAL, NEED_GRAVITY, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'gravity: g~ of the last evaluation'), &
    field_spec_t('metric', COMP_TEN, KIND_REAL, NEED_ASPH, .true., 'SmoothingTensor', '', L1, 1.0_dp, 0.0_dp, &
                 'ASPH smoothing tensor H (length units, ndim x ndim per particle)'), &
    field_spec_t('gmap', COMP_TEN, KIND_REAL, NEED_ASPH, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'ASPH: G_i = M_i^(1/2), eta = G x'), &
    field_spec_t('h_lo', COMP_ONE, KIND_REAL, NEED_ASPH, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'ASPH: shortest principal smoothing length'), &
    field_spec_t('h_hi', COMP_ONE, KIND_REAL, NEED_ASPH, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'ASPH: longest principal smoothing length'), &
    field_spec_t('sigma', COMP_TEN, KIND_REAL, NEED_GRADIENT, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'velocity gradient dv^a/dx^b (ASPH, shock tracking, Balsara)'), &
    field_spec_t('visc_hold', COMP_ONE, KIND_INT, NEED_SWITCH, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'shock tracking: steps the switch stays on'), &
    field_spec_t('approach', COMP_ONE, KIND_REAL, NEED_SWITCH, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'shock tracking: 1 if a pair would cross within a step'), &
    field_spec_t('psi', COMP_TEN, KIND_REAL, NEED_IDEAL_H, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'ASPH ideal-H: second moments of neighbour directions'), &
    field_spec_t('tbin', COMP_ONE, KIND_INT, NEED_BINS, .true., 'TimeBin', '', NODIM, 0.0_dp, 0.0_dp, &
                 'Time bin k of the step dt_max/2^k the particle is on (timestep = bins, docs/timebins.md)'), &
    field_spec_t('ti_beg', COMP_ONE, KIND_I8, NEED_BINS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'time bins: start of the particle''s step on the block''s integer timeline'), &
    field_spec_t('ti_end', COMP_ONE, KIND_I8, NEED_BINS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'time bins: end of the particle''s step on the block''s integer timeline')]

  !> The dark-matter fields, in record order (seq first).
  type(field_spec_t), parameter, public :: dm_fields(*) = [ &
    field_spec_t('seq', COMP_ONE, KIND_I8, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'place in the loaded set (1-based)'), &
    field_spec_t('id', COMP_ONE, KIND_I8, NEED_ALWAYS, .true., 'ParticleIDs', '', NODIM, 0.0_dp, 0.0_dp, &
                 'Unique particle identifiers'), &
    field_spec_t('x', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., 'Coordinates', '', L1, 1.0_dp, 0.0_dp, &
                 'Comoving positions (proper in a static box)'//three), &
    field_spec_t('v', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., 'Velocities', '', [1, 0, -1, 0, 0], -1.0_dp, 0.0_dp, &
                 'Velocities dx/dt in a static box; in comoving runs the canonical momentum per unit mass '// &
                 'a^2 dx/dt'//three), &
    field_spec_t('m', COMP_ONE, KIND_REAL, NEED_ALWAYS, .true., 'Masses', '', [0, 1, 0, 0, 0], 0.0_dp, 0.0_dp, &
                 'Particle masses'), &
    field_spec_t('acc', COMP_VEC, KIND_REAL, NEED_ALWAYS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'g~ of the last force evaluation'), &
    field_spec_t('tbin', COMP_ONE, KIND_INT, NEED_BINS, .true., 'TimeBin', '', NODIM, 0.0_dp, 0.0_dp, &
                 'Time bin k of the step dt_max/2^k the particle is on (timestep = bins, docs/timebins.md)'), &
    field_spec_t('ti_beg', COMP_ONE, KIND_I8, NEED_BINS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'time bins: start of the particle''s step on the block''s integer timeline'), &
    field_spec_t('ti_end', COMP_ONE, KIND_I8, NEED_BINS, .true., '', '', NODIM, 0.0_dp, 0.0_dp, &
                 'time bins: end of the particle''s step on the block''s integer timeline')]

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
    ! (each allocated only when its row's predicate holds: gas_fields below)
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

  ! ------------------------------------------------------------------ the physics' predicates

  !> Which predicates (NEED_*) hold for a run: from the resolved &physics flags and the
  !> options that add fields (the Balsara limiter's gradient, the ideal-H moments, the time
  !> bins).  `bins`: timestep = 'bins'; `blocks`: their first block has opened (the bins'
  !> own fields come with it, so that a snapshot before it has no TimeBin).
  pure function field_needs(phys, balsara, ideal_h, bins, blocks) result(on)
    type(physics_t), intent(in) :: phys
    logical, intent(in) :: balsara, ideal_h, bins, blocks
    logical :: on(N_NEEDS)
    on(NEED_ALWAYS) = .true.
    on(NEED_ASPH) = phys%anisotropic
    on(NEED_VISCOUS) = phys%viscous
    on(NEED_SWITCH) = phys%switched
    on(NEED_GRADIENT) = phys%anisotropic .or. phys%switched .or. (balsara .and. phys%viscous)
    on(NEED_IDEAL_H) = phys%anisotropic .and. ideal_h
    on(NEED_GRAVITY) = phys%gravitating
    on(NEED_BINS) = bins .and. blocks
    on(NEED_DIVV) = .not. phys%anisotropic .or. bins   ! SPH's h prediction; the bins' rho prediction
  end function field_needs

  pure logical function field_is_needed(spec, on)
    type(field_spec_t), intent(in) :: spec
    logical, intent(in) :: on(N_NEEDS)
    field_is_needed = on(spec%need)
  end function field_is_needed

  !> The row of `name` in a field table (0: none).
  pure integer function field_index(table, name) result(k)
    type(field_spec_t), intent(in) :: table(:)
    character(len=*), intent(in) :: name
    do k = 1, size(table)
      if (table(k)%name == name) return
    end do
    k = 0
  end function field_index

  ! ------------------------------------------------------------------ the named arrays

  !> The one place that names each gas field's array: apply `op` to field k (a row of
  !> gas_fields) for n particles of ndim dimensions.  OP_VIEW: `view` points at the data
  !> (unassociated when the field is not allocated).
  subroutine gas_field_do(gas, k, op, ndim, n, view)
    type(gas_t), intent(inout), target :: gas
    integer, intent(in) :: k, op, ndim, n
    type(field_view_t), intent(out) :: view
    select case (trim(gas_fields(k)%name))
    case ('seq');       call array_op(gas%seq, op, ndim, n, view)
    case ('id');        call array_op(gas%id, op, ndim, n, view)
    case ('x');         call array_op(gas%x, op, ndim, n, view)
    case ('v');         call array_op(gas%v, op, ndim, n, view)
    case ('vf');        call array_op(gas%vf, op, ndim, n, view)
    case ('acc');       call array_op(gas%acc, op, ndim, n, view)
    case ('m');         call array_op(gas%m, op, ndim, n, view)
    case ('u');         call array_op(gas%u, op, ndim, n, view)
    case ('uf');        call array_op(gas%uf, op, ndim, n, view)
    case ('rho');       call array_op(gas%rho, op, ndim, n, view)
    case ('h');         call array_op(gas%h, op, ndim, n, view)
    case ('dudt');      call array_op(gas%dudt, op, ndim, n, view)
    case ('divv');      call array_op(gas%divv, op, ndim, n, view)
    case ('pres');      call array_op(gas%pres, op, ndim, n, view)
    case ('cs');        call array_op(gas%cs, op, ndim, n, view)
    case ('mu_max');    call array_op(gas%mu_max, op, ndim, n, view)
    case ('visc_on');   call array_op(gas%visc_on, op, ndim, n, view)
    case ('gacc');      call array_op(gas%gacc, op, ndim, n, view)
    case ('metric');    call array_op(gas%metric, op, ndim, n, view)
    case ('gmap');      call array_op(gas%gmap, op, ndim, n, view)
    case ('h_lo');      call array_op(gas%h_lo, op, ndim, n, view)
    case ('h_hi');      call array_op(gas%h_hi, op, ndim, n, view)
    case ('sigma');     call array_op(gas%sigma, op, ndim, n, view)
    case ('visc_hold'); call array_op(gas%visc_hold, op, ndim, n, view)
    case ('approach');  call array_op(gas%approach, op, ndim, n, view)
    case ('psi');       call array_op(gas%psi, op, ndim, n, view)
    case ('tbin');      call array_op(gas%tbin, op, ndim, n, view)
    case ('ti_beg');    call array_op(gas%ti_beg, op, ndim, n, view)
    case ('ti_end');    call array_op(gas%ti_end, op, ndim, n, view)
    end select                ! a row without a case has kind 0 (tests/unit/test_fields.py)
  end subroutine gas_field_do

  !> As gas_field_do for the dark matter (a row of dm_fields).
  subroutine dm_field_do(dm, k, op, ndim, n, view)
    type(dm_t), intent(inout), target :: dm
    integer, intent(in) :: k, op, ndim, n
    type(field_view_t), intent(out) :: view
    select case (trim(dm_fields(k)%name))
    case ('seq');    call array_op(dm%seq, op, ndim, n, view)
    case ('id');     call array_op(dm%id, op, ndim, n, view)
    case ('x');      call array_op(dm%x, op, ndim, n, view)
    case ('v');      call array_op(dm%v, op, ndim, n, view)
    case ('m');      call array_op(dm%m, op, ndim, n, view)
    case ('acc');    call array_op(dm%acc, op, ndim, n, view)
    case ('tbin');   call array_op(dm%tbin, op, ndim, n, view)
    case ('ti_beg'); call array_op(dm%ti_beg, op, ndim, n, view)
    case ('ti_end'); call array_op(dm%ti_end, op, ndim, n, view)
    end select
  end subroutine dm_field_do

  !> Field k (a row of gas_fields) allocated afresh for n particles of ndim dimensions
  !> (n < 0: released); then gas_view(gas, k) is where its data goes (a checkpoint read).
  subroutine set_gas_field(gas, k, ndim, n)
    type(gas_t), intent(inout), target :: gas
    integer, intent(in) :: k, ndim, n
    type(field_view_t) :: view
    call gas_field_do(gas, k, OP_RELEASE, ndim, 0, view)
    if (n >= 0) call gas_field_do(gas, k, OP_ALLOCATE, ndim, n, view)
  end subroutine set_gas_field

  !> As set_gas_field for a row of dm_fields.
  subroutine set_dm_field(dm, k, ndim, n)
    type(dm_t), intent(inout), target :: dm
    integer, intent(in) :: k, ndim, n
    type(field_view_t) :: view
    call dm_field_do(dm, k, OP_RELEASE, ndim, 0, view)
    if (n >= 0) call dm_field_do(dm, k, OP_ALLOCATE, ndim, n, view)
  end subroutine set_dm_field

  !> Field k's data as a (words per particle, particles) view; unassociated when not allocated.
  function gas_view(gas, k) result(view)
    type(gas_t), intent(inout), target :: gas
    integer, intent(in) :: k
    type(field_view_t) :: view
    call gas_field_do(gas, k, OP_VIEW, 0, 0, view)
  end function gas_view

  function dm_view(dm, k) result(view)
    type(dm_t), intent(inout), target :: dm
    integer, intent(in) :: k
    type(field_view_t) :: view
    call dm_field_do(dm, k, OP_VIEW, 0, 0, view)
  end function dm_view

  logical function gas_field_allocated(gas, k)
    type(gas_t), intent(inout), target :: gas
    integer, intent(in) :: k
    gas_field_allocated = view_associated(gas_view(gas, k))
  end function gas_field_allocated

  logical function dm_field_allocated(dm, k)
    type(dm_t), intent(inout), target :: dm
    integer, intent(in) :: k
    dm_field_allocated = view_associated(dm_view(dm, k))
  end function dm_field_allocated

  pure logical function view_associated(view)
    type(field_view_t), intent(in) :: view
    view_associated = associated(view%r) .or. associated(view%i) .or. associated(view%l)
  end function view_associated

  ! ------------------------------------------------------------------ allocation

  !> n gas particles with the fields every run has (NEED_ALWAYS), zero; seq = 1..n.  The
  !> physics' own fields follow with allocate_gas_fields.
  subroutine allocate_gas(gas, ndim, n)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim, n
    logical :: on(N_NEEDS)
    integer :: i
    call release_gas(gas)
    on = .false.
    on(NEED_ALWAYS) = .true.
    gas%n = n
    gas%n_ghost = 0
    call allocate_gas_fields(gas, ndim, on, n)
    gas%seq = [(int(i, i8), i = 1, n)]
  end subroutine allocate_gas

  !> Every gas field whose predicate holds in `on` (field_needs) and is not allocated yet,
  !> zero, for the particles held (own and halo copies; `n` when there are none yet).
  subroutine allocate_gas_fields(gas, ndim, on, n)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: ndim
    logical, intent(in) :: on(N_NEEDS)
    integer, intent(in), optional :: n
    type(field_view_t) :: view
    integer :: k, np
    np = gas%n + gas%n_ghost
    if (present(n)) np = n
    do k = 1, size(gas_fields)
      if (on(gas_fields(k)%need)) call gas_field_do(gas, k, OP_ALLOCATE, ndim, np, view)
    end do
  end subroutine allocate_gas_fields

  subroutine release_gas(gas)
    type(gas_t), intent(inout) :: gas
    type(field_view_t) :: view
    integer :: k
    do k = 1, size(gas_fields)
      call gas_field_do(gas, k, OP_RELEASE, 0, 0, view)
    end do
    gas%n = 0
    gas%n_ghost = 0
  end subroutine release_gas

  !> A store with the same fields allocated as `src` (contents zero), for n particles.
  subroutine allocate_gas_like(dst, src, ndim, n)
    type(gas_t), intent(inout) :: dst
    type(gas_t), intent(inout) :: src
    integer, intent(in) :: ndim, n
    type(field_view_t) :: view
    integer :: k
    call release_gas(dst)
    dst%n = n
    do k = 1, size(gas_fields)
      if (gas_field_allocated(src, k)) call gas_field_do(dst, k, OP_ALLOCATE, ndim, n, view)
    end do
  end subroutine allocate_gas_like

  !> Every allocated field to n_own + n_ghost entries, keeping the leading ones.
  subroutine resize_gas(gas, n_own, n_ghost)
    type(gas_t), intent(inout) :: gas
    integer, intent(in) :: n_own, n_ghost
    type(field_view_t) :: view
    integer :: k
    do k = 1, size(gas_fields)
      call gas_field_do(gas, k, OP_RESIZE, 0, n_own + n_ghost, view)
    end do
    gas%n = n_own
    gas%n_ghost = n_ghost
  end subroutine resize_gas

  !> n dark-matter particles with the fields every run has, zero; seq = 1..n.
  subroutine allocate_dm(dm, ndim, n)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: ndim, n
    logical :: on(N_NEEDS)
    integer :: i
    call release_dm(dm)
    on = .false.
    on(NEED_ALWAYS) = .true.
    dm%n = n
    call allocate_dm_fields(dm, ndim, on)
    dm%seq = [(int(i, i8), i = 1, n)]
  end subroutine allocate_dm

  subroutine allocate_dm_fields(dm, ndim, on)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: ndim
    logical, intent(in) :: on(N_NEEDS)
    type(field_view_t) :: view
    integer :: k
    do k = 1, size(dm_fields)
      if (on(dm_fields(k)%need)) call dm_field_do(dm, k, OP_ALLOCATE, ndim, dm%n, view)
    end do
  end subroutine allocate_dm_fields

  subroutine release_dm(dm)
    type(dm_t), intent(inout) :: dm
    type(field_view_t) :: view
    integer :: k
    do k = 1, size(dm_fields)
      call dm_field_do(dm, k, OP_RELEASE, 0, 0, view)
    end do
    dm%n = 0
  end subroutine release_dm

  subroutine allocate_dm_like(dst, src, ndim, n)
    type(dm_t), intent(inout) :: dst
    type(dm_t), intent(inout) :: src
    integer, intent(in) :: ndim, n
    type(field_view_t) :: view
    integer :: k
    call release_dm(dst)
    dst%n = n
    do k = 1, size(dm_fields)
      if (dm_field_allocated(src, k)) call dm_field_do(dst, k, OP_ALLOCATE, ndim, n, view)
    end do
  end subroutine allocate_dm_like

  subroutine resize_dm(dm, n)
    type(dm_t), intent(inout) :: dm
    integer, intent(in) :: n
    type(field_view_t) :: view
    integer :: k
    do k = 1, size(dm_fields)
      call dm_field_do(dm, k, OP_RESIZE, 0, n, view)
    end do
    dm%n = n
  end subroutine resize_dm

  !> One field array: allocate (n particles, zero), release, resize to n, or view.
  subroutine array_op_r1(a, op, ndim, n, view)
    real(dp), allocatable, target, intent(inout) :: a(:)
    integer, intent(in) :: op, ndim, n
    type(field_view_t), intent(inout) :: view
    view%kind = KIND_REAL
    select case (op)
    case (OP_ALLOCATE)
      if (allocated(a)) return
      allocate(a(n))
      a = 0.0_dp
    case (OP_RELEASE)
      if (allocated(a)) deallocate(a)
    case (OP_RESIZE)
      if (allocated(a)) call grow1(a, n)
    case (OP_VIEW)
      if (allocated(a)) view%r(1:1, 1:size(a)) => a
    end select
  end subroutine array_op_r1

  subroutine array_op_r2(a, op, ndim, n, view)
    real(dp), allocatable, target, intent(inout) :: a(:, :)
    integer, intent(in) :: op, ndim, n
    type(field_view_t), intent(inout) :: view
    view%kind = KIND_REAL
    select case (op)
    case (OP_ALLOCATE)
      if (allocated(a)) return
      allocate(a(ndim, n))
      a = 0.0_dp
    case (OP_RELEASE)
      if (allocated(a)) deallocate(a)
    case (OP_RESIZE)
      if (allocated(a)) call grow2(a, n)
    case (OP_VIEW)
      if (allocated(a)) view%r => a
    end select
  end subroutine array_op_r2

  subroutine array_op_r3(a, op, ndim, n, view)
    real(dp), allocatable, target, intent(inout) :: a(:, :, :)
    integer, intent(in) :: op, ndim, n
    type(field_view_t), intent(inout) :: view
    view%kind = KIND_REAL
    select case (op)
    case (OP_ALLOCATE)
      if (allocated(a)) return
      allocate(a(ndim, ndim, n))
      a = 0.0_dp
    case (OP_RELEASE)
      if (allocated(a)) deallocate(a)
    case (OP_RESIZE)
      if (allocated(a)) call grow3(a, n)
    case (OP_VIEW)
      if (allocated(a)) view%r(1:size(a, 1)*size(a, 2), 1:size(a, 3)) => a
    end select
  end subroutine array_op_r3

  subroutine array_op_i1(a, op, ndim, n, view)
    integer, allocatable, target, intent(inout) :: a(:)
    integer, intent(in) :: op, ndim, n
    type(field_view_t), intent(inout) :: view
    view%kind = KIND_INT
    select case (op)
    case (OP_ALLOCATE)
      if (allocated(a)) return
      allocate(a(n))
      a = 0
    case (OP_RELEASE)
      if (allocated(a)) deallocate(a)
    case (OP_RESIZE)
      if (allocated(a)) call grow_int(a, n)
    case (OP_VIEW)
      if (allocated(a)) view%i(1:1, 1:size(a)) => a
    end select
  end subroutine array_op_i1

  subroutine array_op_l1(a, op, ndim, n, view)
    integer(i8), allocatable, target, intent(inout) :: a(:)
    integer, intent(in) :: op, ndim, n
    type(field_view_t), intent(inout) :: view
    view%kind = KIND_I8
    select case (op)
    case (OP_ALLOCATE)
      if (allocated(a)) return
      allocate(a(n))
      a = 0
    case (OP_RELEASE)
      if (allocated(a)) deallocate(a)
    case (OP_RESIZE)
      if (allocated(a)) call grow_i8(a, n)
    case (OP_VIEW)
      if (allocated(a)) view%l(1:1, 1:size(a)) => a
    end select
  end subroutine array_op_l1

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
end module asph_particles
