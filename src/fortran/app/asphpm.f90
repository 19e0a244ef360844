!> asphpm: the standalone program.  `mpirun -np N asphpm SCENE [--out DIR] [--force]`
!>
!> Reads the scene with the engine's own reader (asph_scene, as the Python driver does),
!> the IC file DIR/<ic_file> that `asph ic SCENE` wrote, evolves to each output time with
!> asph_integrator's evolve and writes DIR/<snapshot_prefix>_NNN.h5 on rank 0 after each.
!> DIR defaults to out/<scene name>.  Each rank keeps its own slab (asph_domain) after
!> every rank reads the IC file; errors are agreed on collectively, the lowest failing
!> rank prints one line `asphpm: error: ...` to stderr and the program exits with the
!> error's code (asph_errors: 2 input, 3 state, 4 unavailable, 5 internal, 6 file I/O).
!>
!> Checkpoints and restarts (docs/restart.md): the scene's &output checkpoint_every,
!> checkpoint_steps, checkpoint_at_outputs write DIR/<prefix>_checkpoint.h5 (two
!> generations); SIGTERM or SIGINT finishes the step, writes one and exits with
!> exit_stopped; `--restart` continues from the newest good checkpoint in DIR.
program asphpm
  use, intrinsic :: iso_fortran_env, only: output_unit, error_unit
  use mpi_f08
  use asph_kinds, only: dp, i8, path_len, msg_len
  use asph_errors, only: ERR_INPUT, ERR_STATE, raise_error, last_error_message, last_error_facts, &
                         set_error_facts, error_facts_t
  use asph_state, only: state_t
  use asph_scene, only: read_scene
  use asph_domain, only: domain_init
  use asph_integrator, only: evolve
  use asph_clock, only: n_outputs
  use asph_physics, only: describe_physics
  use asph_timers, only: n_phases, phase_names
  use asph_snapshot, only: read_ic, write_snapshot, read_text_file
  use asph_exchange, only: gather_gas, gather_dm
  use asph_particles, only: gas_t, dm_t
  use asph_build_info, only: asph_version, asph_git_revision
  use asph_checkpoint_io, only: write_checkpoint, read_checkpoint, scene_changes
  use, intrinsic :: iso_c_binding, only: c_int
  implicit none

  !> The exit code of a run stopped by SIGTERM/SIGINT after writing its checkpoint
  !> (EX_TEMPFAIL of sysexits.h: try again, with --restart).
  integer, parameter :: exit_stopped = 75

  interface
    subroutine catch_stop_signals() bind(C, name='asph_catch_stop_signals')
    end subroutine catch_stop_signals
    integer(c_int) function stop_signal() bind(C, name='asph_stop_signal')
      import :: c_int
    end function stop_signal
  end interface

  type(state_t) :: s
  integer :: e, rank, nranks

  call MPI_Init(e)
  call MPI_Comm_rank(MPI_COMM_WORLD, rank, e)
  call MPI_Comm_size(MPI_COMM_WORLD, nranks, e)
  call main()
  call MPI_Finalize(e)

contains

  subroutine main()
    character(len=path_len) :: scene_path, out_dir, ic_path
    character(len=path_len), allocatable :: targets(:)
    character(len=:), allocatable :: scene_text
    real(dp), allocatable :: times(:)
    real(dp) :: wall0, wall_start, tmax(n_phases)
    character(len=msg_len) :: text
    character(len=3) :: nnn
    character(len=:), allocatable :: old_scene, changed
    character(len=path_len) :: ckpt_used
    logical :: force, help, exists, reached, restart, fallback, due
    integer :: ierr, nout, k, k0, steps0, n_changed, flags(2)
    integer(i8) :: last_ckpt_step
    real(dp) :: last_ckpt_wall
    character(len=1) :: clock     ! 't', or 'a' (scale factor) with expansion
    type(gas_t) :: all_gas
    type(dm_t) :: all_dm

    call parse_arguments(scene_path, out_dir, force, help, restart, fallback, ierr)
    call check(ierr)
    if (help) then
      if (rank == 0) call usage()
      return
    end if

    call read_scene(trim(scene_path), s%cfg, ierr)
    call check(ierr)
    clock = merge('a', 't', s%cfg%phys%expanding)
    call domain_init(s%dom, MPI_COMM_WORLD%MPI_VAL, ierr)
    call check(ierr)
    if (len_trim(out_dir) == 0) out_dir = 'out/'//trim(s%cfg%name)
    if (s%cfg%ic_file(1:1) == '/') then
      ic_path = s%cfg%ic_file
    else
      ic_path = trim(out_dir)//'/'//trim(s%cfg%ic_file)
    end if

    nout = n_outputs(s%cfg%time)
    if (nout == 0) then
      times = [s%cfg%time%t_end]
    else
      times = s%cfg%time%outputs(1:nout)
    end if
    nout = size(times)
    allocate(targets(nout))
    do k = 1, nout
      write(nnn, '(i3.3)') k - 1
      targets(k) = trim(out_dir)//'/'//trim(s%cfg%snapshot_prefix)//'_'//nnn//'.h5'
    end do
    ! Never overwrite a snapshot unless asked: every name is checked before any work (a
    ! restart rewrites the ones after its checkpoint, identically).
    if (rank == 0 .and. .not. force .and. .not. restart) then
      do k = 1, nout
        inquire(file=trim(targets(k)), exist=exists)
        if (exists) then
          call raise_error(ERR_INPUT, 'snapshot '''//trim(targets(k))//''' exists; use --force to overwrite', ierr)
          exit
        end if
      end do
    end if
    call check(ierr)

    ! The snapshot records the scene file as given; on the resolved scene that `asph ic`
    ! writes (<out>/scene.nml) this is the text the Python driver records too.
    if (rank == 0) call read_text_file(trim(scene_path), scene_text, ierr)
    call check(ierr)
    if (restart) then
      call read_checkpoint(trim(out_dir), s, fallback, old_scene, k0, ckpt_used, ierr)
      call check(ierr)
      if (rank == 0) then         ! the scene must be the checkpoint's, up to the safe keys
        call scene_changes(old_scene, scene_text, changed, n_changed, ierr)
        if (ierr == 0 .and. n_changed > 0) &
          call raise_error(ERR_INPUT, 'the scene differs from the checkpoint''s in '//changed// &
                           ' (a restart may change only t_end, outputs, figure and the checkpoint cadence)', ierr)
      end if
      call check(ierr)
      if (rank == 0) then
        write(output_unit, '(a,i0,a,es12.5e3,a,i3.3,a)') 'asphpm: restart from '''//trim(ckpt_used)//''' (step ', &
          s%step, ', '//clock//' = ', s%t, '; next snapshot ', k0 - 1, ')'
        flush(output_unit)
      end if
    else
      k0 = 1
      call read_ic(trim(ic_path), s, ierr)
      call check(ierr)
      if (times(1) < s%t) then
        write(text, '(a,es12.5e3,a,es12.5e3)') 'scene '''//trim(scene_path)//''': the first output time ', times(1), &
          ' precedes the IC file''s time ', s%t
        call raise_error(ERR_INPUT, trim(text), ierr)
      end if
      call check(ierr)
      if (rank == 0) then
        write(output_unit, '(a,i0,a,i0,a)') 'asphpm '//asph_version//' (git '//asph_git_revision//'): scene '''// &
          trim(s%cfg%name)//''' (', s%cfg%ndim, 'D) on ', nranks, ' rank(s); '//trim(describe_physics(s%cfg%phys))
        write(output_unit, '(a,i0,a,i0,a,es12.5e3)') 'asphpm: IC '''//trim(ic_path)//''': ', s%gas%n, ' gas, ', &
          s%dm%n, ' dark-matter particles at '//clock//' = ', s%t
        flush(output_unit)
      end if
    end if
    ! The steps do not depend on how often evolve is asked (asph_integrator): one step per
    ! call changes nothing but makes every step a place to checkpoint or stop.
    call catch_stop_signals()
    wall_start = MPI_Wtime()
    last_ckpt_wall = wall_start
    last_ckpt_step = s%step
    k = k0
    wall0 = MPI_Wtime()
    steps0 = int(s%step)
    do while (k <= nout)
      call evolve(s, times(k), 1, reached, ierr)
      if (rank == 0) call print_warnings()
      if (ierr == ERR_STATE) call write_crash_dump(out_dir, scene_text)   ! then check() exits with 3
      call check(ierr)
      due = .false.
      if (reached) then
        call gather_gas(s%dom, s%cfg%ndim, s%gas, all_gas)     ! every particle, in the IC's order
        call gather_dm(s%dom, s%cfg%ndim, s%dm, all_dm)
        if (rank == 0) call write_snapshot(trim(targets(k)), s, all_gas, all_dm, scene_text, asph_version, &
                                           asph_git_revision, ierr)
        call check(ierr)
        if (rank == 0) then
          write(output_unit, '(a,es14.7e3,a,i0,a,i0,a)') 'asphpm: '//clock//' = ', s%t, '  steps ', &
            s%step - steps0, ' (total ', s%step, ')  wall '//seconds(MPI_Wtime() - wall0)//' s  -> '// &
            trim(targets(k))
          flush(output_unit)
        end if
        k = k + 1
        wall0 = MPI_Wtime()
        steps0 = int(s%step)
        due = s%cfg%checkpoint_at_outputs
      end if
      call signal_hook()
      ! what is due, agreed over the ranks: a stop signal on any, the wall clock of rank 0
      flags = [int(stop_signal()), 0]
      if (rank == 0 .and. s%cfg%checkpoint_every > 0.0_dp) then
        if (MPI_Wtime() - last_ckpt_wall >= s%cfg%checkpoint_every) flags(2) = 1
      end if
      call MPI_Allreduce(MPI_IN_PLACE, flags, 2, MPI_INTEGER, MPI_MAX, MPI_COMM_WORLD, e)
      if (s%cfg%checkpoint_steps > 0) then
        if (s%step - last_ckpt_step >= s%cfg%checkpoint_steps) due = .true.
      end if
      if (flags(2) /= 0) due = .true.
      if ((due .and. s%step /= last_ckpt_step) .or. flags(1) /= 0) then
        call write_checkpoint(trim(out_dir), s, scene_text, asph_version, asph_git_revision, k, ierr)
        call check(ierr)
        last_ckpt_step = s%step
        last_ckpt_wall = MPI_Wtime()
      end if
      if (flags(1) /= 0) then
        if (rank == 0) then
          write(output_unit, '(a,i0,a,i0,a,i0,a)') 'asphpm: stopped by signal ', flags(1), ' at step ', s%step, &
            '; checkpoint written; continue with --restart (exit ', exit_stopped, ')'
          flush(output_unit)
        end if
        call MPI_Finalize(e)
        call exit(exit_stopped)
      end if
    end do

  call MPI_Reduce(s%timers%seconds, tmax, n_phases, MPI_DOUBLE_PRECISION, MPI_MAX, 0, MPI_COMM_WORLD, e)
  if (rank == 0) then
    write(output_unit, '(a)') 'asphpm: done in '//seconds(MPI_Wtime() - wall_start)// &
      ' s; time per phase (s, maximum over ranks):'
    do k = 1, n_phases
      write(output_unit, '(2x,a12,f12.4)') phase_names(k), tmax(k)
    end do
    flush(output_unit)
    call print_warning_summary()
  end if
  end subroutine main

  !> After a state error (every rank has it, agreed): the state as it is, gathered, as
  !> DIR/<prefix>_crash.h5 (a name no good snapshot has), marked a crash dump; the error
  !> (and so the exit code 3) stands whatever the write does.
  subroutine write_crash_dump(out_dir, scene_text)
    character(len=*), intent(in) :: out_dir, scene_text
    type(gas_t) :: all_gas
    type(dm_t) :: all_dm
    character(len=path_len) :: path
    character(len=msg_len) :: message
    type(error_facts_t) :: facts
    integer :: werr, dummy
    message = last_error_message()
    facts = last_error_facts()
    path = trim(out_dir)//'/'//trim(s%cfg%snapshot_prefix)//'_crash.h5'
    call gather_gas(s%dom, s%cfg%ndim, s%gas, all_gas)
    call gather_dm(s%dom, s%cfg%ndim, s%dm, all_dm)
    if (rank == 0) then
      call write_snapshot(trim(path), s, all_gas, all_dm, scene_text, asph_version, asph_git_revision, &
                          werr, crash=.true.)
      if (werr == 0) write(error_unit, '(a)') 'asphpm: crash dump: '//trim(path)
    end if
    call raise_error(ERR_STATE, trim(message), dummy)    ! the state error stands
    call set_error_facts(facts)
  end subroutine write_crash_dump

  !> The test hook (tests/test_restart.py): ASPH_TEST_SIGNAL_AT_STEP = N sends this process
  !> SIGTERM after step N, as a batch system would, at a step the test knows.
  subroutine signal_hook()
    character(len=32) :: value
    integer :: length, status, ios, n
    call get_environment_variable('ASPH_TEST_SIGNAL_AT_STEP', value, length, status)
    if (status /= 0 .or. length == 0) return
    read(value, *, iostat=ios) n
    if (ios == 0 .and. s%step == n) call kill(getpid(), 15)
  end subroutine signal_hook

  !> The warnings raised since the last call (asph_warnings; rate-limited there), one line
  !> each on stderr.
  subroutine print_warnings()
    use asph_warnings, only: next_warning_line
    character(len=msg_len) :: line
    logical :: got
    do
      call next_warning_line(line, got)
      if (.not. got) exit
      write(error_unit, '(a)') 'asphpm: warning: '//trim(line)
    end do
    flush(error_unit)
  end subroutine print_warnings

  !> At the end: how many warnings of each kind the run raised (also in every snapshot's
  !> /Code Warnings).
  subroutine print_warning_summary()
    use asph_warnings, only: warning_total, warning_kinds, warning_summary
    integer :: k
    if (warning_total() == 0) return
    write(error_unit, '(a,i0,a)') 'asphpm: the run raised ', warning_total(), ' warnings:'
    do k = 1, warning_kinds()
      write(error_unit, '(2x,a)') trim(warning_summary(k))
    end do
    flush(error_unit)
  end subroutine print_warning_summary

  !> Seconds with three decimals and a leading zero.
  function seconds(x) result(text)
    real(dp), intent(in) :: x
    character(len=:), allocatable :: text
    character(len=32) :: buf
    write(buf, '(f20.3)') x
    text = trim(adjustl(buf))
  end function seconds

  subroutine parse_arguments(scene_path, out_dir, force, help, restart, fallback, ierr)
    character(len=*), intent(out) :: scene_path, out_dir
    logical, intent(out) :: force, help, restart, fallback
    integer, intent(out) :: ierr
    character(len=path_len) :: arg
    integer :: k, n, length, status
    scene_path = ''
    out_dir = ''
    force = .false.
    help = .false.
    restart = .false.
    fallback = .false.
    ierr = 0
    n = command_argument_count()
    k = 0
    do while (k < n)
      k = k + 1
      call get_command_argument(k, arg, length, status)
      if (status /= 0) then
        call raise_error(ERR_INPUT, 'an argument is too long (see asphpm --help)', ierr)
        return
      end if
      select case (arg)
      case ('-h', '--help')
        help = .true.
        return
      case ('--force', '-f')
        force = .true.
      case ('--restart', '--restart-fallback')
        restart = .true.
        fallback = arg == '--restart-fallback'
        if (k < n) then           ! an optional DIR: the run's directory (as --out)
          call get_command_argument(k + 1, arg, length, status)
          if (arg(1:1) /= '-' .and. len_trim(scene_path) > 0) then
            out_dir = arg
            k = k + 1
          end if
        end if
      case ('--out', '-o')
        if (k == n) then
          call raise_error(ERR_INPUT, arg(1:length)//' needs a directory (see asphpm --help)', ierr)
          return
        end if
        k = k + 1
        call get_command_argument(k, out_dir, length, status)
      case default
        if (arg(1:6) == '--out=') then
          out_dir = arg(7:)
        else if (arg(1:1) == '-') then
          call raise_error(ERR_INPUT, 'unknown option '''//trim(arg)//''' (see asphpm --help)', ierr)
          return
        else if (len_trim(scene_path) > 0) then
          call raise_error(ERR_INPUT, 'more than one SCENE given: '''//trim(scene_path)//''' and '''// &
                           trim(arg)//''' (see asphpm --help)', ierr)
          return
        else
          scene_path = arg
        end if
      end select
    end do
    if (len_trim(scene_path) == 0) call raise_error(ERR_INPUT, 'no SCENE given (see asphpm --help)', ierr)
  end subroutine parse_arguments

  subroutine usage()
    write(output_unit, '(a)') &
      'usage: [mpirun -np N] asphpm SCENE [--out DIR] [--force] [--restart [DIR]] [--restart-fallback [DIR]]', &
      '', &
      'Evolve the scene SCENE (a namelist file) from the IC file DIR/<ic_file> that', &
      '`asph ic SCENE` wrote, and write DIR/<snapshot_prefix>_NNN.h5 at each output time', &
      '(&time outputs; t_end if there are none; scale factors with expansion = ''eds'').', &
      '', &
      'options:', &
      '  -o, --out DIR   directory of the IC file and the snapshots (default: out/<scene name>)', &
      '  -f, --force     overwrite existing snapshots (without it, any existing one is an error)', &
      '  --restart [DIR] continue from the newest good checkpoint DIR/<prefix>_checkpoint.h5', &
      '                  (DIR as --out) with the same snapshot names and output times; the', &
      '                  scene may change only t_end, outputs, figure and the checkpoint cadence', &
      '  --restart-fallback [DIR]  as --restart, and a corrupt newest checkpoint falls back to', &
      '                  the previous one (<prefix>_checkpoint_prev.h5) instead of an error', &
      '  -h, --help      show this help and exit', &
      '', &
      'exit status: 0 success, 2 bad input (arguments, scene, IC file), 3 the state became', &
      'invalid, 4 physics not available yet, 5 internal error, 6 a file could not be read or', &
      'written, 75 stopped by SIGTERM/SIGINT after writing a checkpoint (docs/restart.md).', &
      'Errors are one line on stderr: asphpm: error: <message>', &
      '', &
      'asphpm '//asph_version//' (git '//asph_git_revision//')'
  end subroutine usage

  !> Collective: if any rank has ierr /= 0, the lowest such rank prints its message and
  !> every rank finalises MPI and exits with that rank's error code.
  subroutine check(ierr)
    integer, intent(in) :: ierr
    integer :: mine, first, code
    mine = nranks
    if (ierr /= 0) mine = rank
    call MPI_Allreduce(mine, first, 1, MPI_INTEGER, MPI_MIN, MPI_COMM_WORLD, e)
    if (first == nranks) return
    code = ierr
    call MPI_Bcast(code, 1, MPI_INTEGER, first, MPI_COMM_WORLD, e)
    if (rank == first) then
      write(error_unit, '(a)') 'asphpm: error: '//trim(last_error_message())
      flush(error_unit)
    end if
    call MPI_Finalize(e)
    call exit(code)
  end subroutine check
end program asphpm
