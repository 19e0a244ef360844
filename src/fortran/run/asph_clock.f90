!> Time control (namelist group `&time`): end time, output times, and the timestep
!> criteria of PHYSICS.md §1.5 (Courant with the viscous terms, and the force criterion).
!> With expansion = 'eds' the scene's times (t_end, outputs, a_start) are scale factors.
module asph_clock
  use asph_kinds, only: dp, msg_len
  use asph_errors, only: ERR_INPUT, raise_error
  implicit none
  private
  public :: time_params_t, max_outputs, read_time_nml, write_time_nml, n_outputs

  integer, parameter :: max_outputs = 256

  type :: time_params_t
    real(dp) :: t_end = 1.0_dp                 !< end of the run (a scale factor with expansion)
    real(dp) :: outputs(max_outputs) = -1.0_dp !< snapshot times or scale factors (unset: negative)
    real(dp) :: cfl = 0.3_dp                   !< Courant number C_cfl
    real(dp) :: force_coeff = 0.25_dp          !< C_f of dt = C_f sqrt(h / |a|)
    integer :: max_steps = 10000000            !< give up (an error) after this many steps
    real(dp) :: a_start = 0.0_dp               !< scale factor of the initial conditions (expansion only)
    !> The run stops (a state error) when a step falls below this fraction of the output
    !> interval being integrated (a collapsing timestep); 0: no floor.
    real(dp) :: dt_min_fraction = 1e-6_dp
    !> 'global': one step for all (the minimum of every criterion); 'bins': each particle on
    !> its own power-of-two bin dt_k = dt_max / 2^k (asph_timebins, docs/timebins.md)
    character(len=8) :: timestep = 'global'
    integer :: max_bins = 30                   !< bins: the deepest bin (the timeline's resolution)
    real(dp) :: dt_max = 0.0_dp                !< bins: the longest step (t, or tau with expansion); 0: to the next output
    logical :: bin_limiter = .true.            !< bins: the neighbour limiter and wake-up (off only to show why)
    !> bins with gravity: 'step': the long-range force (PM, sheets) solved and kicked on its own
    !> step, the finest of every particle's gravity criteria (GADGET-2's split); 'tick': solved
    !> at every tick with an active particle (docs/timebins.md)
    character(len=8) :: long_range = 'step'
    !> A warning when the steps to t_end projected from the last few steps exceed this
    !> many times what the first steps projected (asph_checks' check_pace); 0: never.
    real(dp) :: slow_factor = 100.0_dp
  end type time_params_t

contains

  subroutine read_time_nml(unit, p, ierr)
    integer, intent(in) :: unit
    type(time_params_t), intent(inout) :: p
    integer, intent(out) :: ierr
    real(dp) :: t_end, outputs(max_outputs), cfl, force_coeff, a_start, dt_min_fraction, dt_max, slow_factor
    integer :: max_steps, ios, k, nout, max_bins
    character(len=8) :: timestep
    logical :: bin_limiter
    character(len=8) :: long_range
    character(len=msg_len) :: iom
    namelist /time/ t_end, outputs, cfl, force_coeff, max_steps, a_start, dt_min_fraction, timestep, max_bins, &
                    dt_max, bin_limiter, slow_factor, long_range
    t_end = p%t_end
    long_range = p%long_range
    bin_limiter = p%bin_limiter
    timestep = p%timestep
    max_bins = p%max_bins
    dt_max = p%dt_max
    outputs = p%outputs
    cfl = p%cfl
    force_coeff = p%force_coeff
    max_steps = p%max_steps
    a_start = p%a_start
    dt_min_fraction = p%dt_min_fraction
    slow_factor = p%slow_factor
    ierr = 0
    rewind(unit)
    read(unit, nml=time, iostat=ios, iomsg=iom)
    if (ios > 0) then
      call raise_error(ERR_INPUT, 'scene group &time: '//trim(iom), ierr)
      return
    end if
    if (.not. (t_end > 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &time: t_end must be positive', ierr)
      return
    end if
    if (.not. (cfl > 0.0_dp .and. cfl <= 1.0_dp) .or. .not. (force_coeff > 0.0_dp .and. force_coeff <= 1.0_dp)) then
      write(iom, '(a,es11.4e3,a,es11.4e3,a)') 'scene group &time: cfl = ', cfl, ' and force_coeff = ', &
        force_coeff, ': both must lie in (0, 1]'
      call raise_error(ERR_INPUT, trim(iom), ierr)
      return
    end if
    if (.not. (dt_min_fraction >= 0.0_dp .and. dt_min_fraction < 1.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &time: dt_min_fraction must lie in [0, 1)', ierr)
      return
    end if
    if (.not. (slow_factor >= 0.0_dp)) then
      call raise_error(ERR_INPUT, 'scene group &time: slow_factor must be >= 0 (0: no pace warning)', ierr)
      return
    end if
    if (max_steps < 1) then
      call raise_error(ERR_INPUT, 'scene group &time: max_steps must be >= 1', ierr)
      return
    end if
    nout = count(outputs >= 0.0_dp)
    do k = 1, nout
      if (outputs(k) < 0.0_dp .or. outputs(k) > t_end*(1.0_dp + 1e-12_dp)) then
        call raise_error(ERR_INPUT, 'scene group &time: outputs must be increasing times in [0, t_end]', ierr)
        return
      end if
      if (k > 1) then
        if (outputs(k) <= outputs(k - 1)) then
          call raise_error(ERR_INPUT, 'scene group &time: outputs must be increasing', ierr)
          return
        end if
      end if
    end do
    if (.not. (a_start >= 0.0_dp .and. a_start < t_end)) then
      call raise_error(ERR_INPUT, 'scene group &time: a_start must lie in [0, t_end)', ierr)
      return
    end if
    if (timestep /= 'global' .and. timestep /= 'bins') then
      call raise_error(ERR_INPUT, 'scene group &time: timestep must be ''global'' or ''bins''', ierr)
      return
    end if
    if (long_range /= 'step' .and. long_range /= 'tick') then
      call raise_error(ERR_INPUT, 'scene group &time: long_range must be ''step'' or ''tick''', ierr)
      return
    end if
    if (max_bins < 1 .or. max_bins > 50 .or. dt_max < 0.0_dp) then
      call raise_error(ERR_INPUT, 'scene group &time: max_bins must lie in [1, 50] and dt_max >= 0', ierr)
      return
    end if
    p = time_params_t(t_end, outputs, cfl, force_coeff, max_steps, a_start, dt_min_fraction, timestep, max_bins, &
                      dt_max, bin_limiter, long_range, slow_factor)
  end subroutine read_time_nml

  subroutine write_time_nml(unit, p)
    integer, intent(in) :: unit
    type(time_params_t), intent(in) :: p
    real(dp) :: t_end, outputs(max_outputs), cfl, force_coeff, a_start, dt_min_fraction, dt_max, slow_factor
    integer :: max_steps, max_bins
    character(len=8) :: timestep
    logical :: bin_limiter
    character(len=8) :: long_range
    namelist /time/ t_end, outputs, cfl, force_coeff, max_steps, a_start, dt_min_fraction, timestep, max_bins, &
                    dt_max, bin_limiter, slow_factor, long_range
    t_end = p%t_end
    long_range = p%long_range
    bin_limiter = p%bin_limiter
    timestep = p%timestep
    max_bins = p%max_bins
    dt_max = p%dt_max
    outputs = p%outputs
    cfl = p%cfl
    force_coeff = p%force_coeff
    max_steps = p%max_steps
    a_start = p%a_start
    dt_min_fraction = p%dt_min_fraction
    slow_factor = p%slow_factor
    write(unit, nml=time)
  end subroutine write_time_nml

  integer pure function n_outputs(p)
    type(time_params_t), intent(in) :: p
    n_outputs = count(p%outputs >= 0.0_dp)
  end function n_outputs
end module asph_clock
