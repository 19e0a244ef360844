!> All run state in one place: the configuration, the particles, the clock, the pair
!> list, the counters and the timers.  Whatever a restart needs lives here.
module asph_state
  use asph_kinds, only: dp, i8, name_len
  use asph_scene, only: config_t
  use asph_domain, only: domain_t
  use asph_particles, only: gas_t, dm_t, field_needs, N_NEEDS
  use asph_neighbours, only: pairs_t
  use asph_timers, only: timers_t
  use asph_gravity, only: gravity_t
  use asph_exchange, only: halo_t
  use asph_timebins, only: timeline_t
  implicit none
  private
  public :: state_t, run_field_needs

  type :: state_t
    type(config_t) :: cfg
    type(domain_t) :: dom
    type(gas_t) :: gas
    type(dm_t) :: dm
    type(pairs_t) :: pairs
    type(halo_t) :: halo              !< the gas halo from the other ranks' slabs (asph_exchange)
    type(timers_t) :: timers
    type(gravity_t) :: grav           !< PM mesh and plans (gravity = 'pm' only)
    type(timeline_t) :: tl            !< timestep = 'bins': the block's integer timeline
    real(dp) :: t = 0.0_dp            !< the scene's time: t, or the scale factor a with expansion
    real(dp) :: dt = 0.0_dp           !< the last step taken (in t, or in tau with expansion)
    real(dp) :: tau = 0.0_dp          !< superconformal time tau(a) (expansion only, PHYSICS.md §1.1)
    !> d ln a / d tau at the state's time (0 in a static box): the Hubble term of the
    !> viscosity (Hdot x_ij, PHYSICS.md §2.5) and the switch's Hubble time use it.
    real(dp) :: hubble_tau = 0.0_dp
    integer(i8) :: step = 0           !< steps taken since the start of the run
    !> What limited the last step dt (PHYSICS.md §1.5: 'courant', 'force', 'tensor', 'wall',
    !> 'expansion', 'dark-matter force'; 'output time' when shortened to land on one) and
    !> the particle (id) that set it: reported with every state error.
    character(len=name_len) :: dt_criterion = ''
    integer(i8) :: dt_particle = -1
    real(dp) :: dt_try = 0.0_dp       !< the step being taken (what an error during it reports)
    real(dp) :: rho_bar_gas = 0.0_dp  !< mean gas density (total gas mass / box volume)
    logical :: forces_ready = .false. !< accelerations are those of the current state
    logical :: shared_out = .false.   !< the particles live on the ranks of their slabs
    integer :: order_cells = 1        !< cells per axis of the particles' order (asph_exchange)
    integer :: n_gas_total = 0        !< gas particles on all ranks
    integer :: n_dm_total = 0         !< dark-matter particles on all ranks
  end type state_t

contains

  !> Which per-particle fields the run's physics allocates (asph_particles' NEED_*
  !> predicates).  `blocks`: the time bins' first block has opened (their fields come with it).
  pure function run_field_needs(cfg, blocks) result(on)
    type(config_t), intent(in) :: cfg
    logical, intent(in) :: blocks
    logical :: on(N_NEEDS)
    on = field_needs(cfg%phys, cfg%visc%balsara, cfg%asph%ideal_h_weight > 0.0_dp, &
                     cfg%time%timestep == 'bins', blocks)
  end function run_field_needs
end module asph_state
