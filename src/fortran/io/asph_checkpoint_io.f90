!> Checkpoint files (docs/restart.md): a snapshot (asph_snapshot's layout, readable by
!> every snapshot reader) plus a /Checkpoint group holding, for each rank, the run state
!> that asph_checkpoint's run_state_fields lists, the resolved scene, the output schedule
!> position, the format and code version and a checksum over all of it.
!>
!> Written safely: rank 0 writes DIR/<prefix>_checkpoint.h5.new, fsyncs it, renames the
!> present checkpoint to <prefix>_checkpoint_prev.h5 and the new one into its place, and
!> fsyncs the directory; a crash at any moment leaves a complete checkpoint behind (the
!> present one, or the previous one between the two renames).  Read: the checksum and the
!> format version are verified before anything is used; a corrupt file is refused, or
!> with `fallback` the previous generation is taken.
module asph_checkpoint_io
  use, intrinsic :: iso_c_binding, only: c_int, c_char, c_null_char, c_loc
  use, intrinsic :: iso_fortran_env, only: error_unit
  use mpi_f08
  use hdf5
  use asph_kinds, only: dp, i8, path_len, msg_len
  use asph_errors, only: ERR_IO, ERR_INPUT, raise_error
  use asph_state, only: state_t
  use asph_checkpoint, only: field_io_t, run_state_fields, checksum_add_reals, checksum_add_ints, &
                             checksum_add_text, CK_GAS, CK_DM, CK_LIST, checkpoint_format_version, prepare_reshare
  use asph_h5, only: h5_init, h5_group, h5_open_group, h5_close_group, h5_exists, h5_failed, attr_int32, &
                     attr_int64, attr_int64s, attr_real, attr_string, dset_reals, dset_close, &
                     read_attr_int64s, read_dset_shape, read_dset_reals, read_dset_int64s
  use asph_snapshot, only: write_snapshot
  use asph_exchange, only: gather_gas, gather_dm
  use asph_particles, only: gas_t, dm_t
  use asph_nml_flatten, only: nml_entry_t, flatten_namelist
  use asph_integrator, only: resume_run
  implicit none
  private
  public :: write_checkpoint, read_checkpoint, checkpoint_path, scene_changes, safe_keys

  !> Scene keys a restart may change (docs/restart.md): the end, the output times and the
  !> checkpoint cadence, and what is drawn; any other change is refused.
  character(len=32), parameter :: safe_keys(6) = [character(len=32) :: 'time.t_end', 'time.outputs', &
    'output.checkpoint_every', 'output.checkpoint_steps', 'output.checkpoint_at_outputs', 'output.figure']

  !> Writes the fields of every rank (gathered to rank 0) into /Checkpoint/Rank_NNNN/.
  type, extends(field_io_t) :: h5_writer_t
    type(MPI_Comm) :: comm
    integer :: rank = 0, nranks = 1
    integer(hid_t), allocatable :: ranks(:)  !< rank 0: the open Rank_NNNN groups (0:nranks-1)
    integer(i8) :: sum(2) = 0
    integer :: err = 0
  contains
    procedure :: reals => write_reals
    procedure :: ints => write_ints
  end type h5_writer_t

  !> Reads this rank's fields (same rank count), or every rank's own particles
  !> concatenated (another rank count); `verify`: reads every rank's fields only into the
  !> checksum (rank 0, before anything is used).
  type, extends(field_io_t) :: h5_reader_t
    integer(hid_t), allocatable :: ranks(:)  !< the open Rank_NNNN groups (0:nold-1)
    integer :: nold = 1, me = 0
    logical :: same = .true., verify = .false.
    integer(i8), allocatable :: n_gas(:), n_dm(:)   !< own particles of each old rank
    integer(i8) :: sum(2) = 0
    integer :: err = 0
  contains
    procedure :: reals => read_reals
    procedure :: ints => read_ints
  end type h5_reader_t

  interface
    integer(c_int) function c_fsync_path(path) bind(C, name='asph_fsync_path')
      import :: c_int, c_char
      character(kind=c_char), intent(in) :: path(*)
    end function c_fsync_path
  end interface

  integer, save :: n_written = 0    !< checkpoints written by this process (the test hook)

contains

  !> DIR/<prefix>_checkpoint.h5, or the previous generation <prefix>_checkpoint_prev.h5.
  function checkpoint_path(dir, prefix, previous) result(path)
    character(len=*), intent(in) :: dir, prefix
    logical, intent(in) :: previous
    character(len=:), allocatable :: path
    if (previous) then
      path = trim(dir)//'/'//trim(prefix)//'_checkpoint_prev.h5'
    else
      path = trim(dir)//'/'//trim(prefix)//'_checkpoint.h5'
    end if
  end function checkpoint_path

  ! ================================================================ writing
  !> Write the checkpoint of the whole run (collective; rank 0 writes the file).
  !> next_output: the index (1-based) of the next output time to be written.
  subroutine write_checkpoint(dir, s, scene_text, version, git_revision, next_output, ierr)
    character(len=*), intent(in) :: dir, scene_text, version, git_revision
    type(state_t), intent(inout) :: s
    integer, intent(in) :: next_output
    integer, intent(out) :: ierr
    type(gas_t) :: all_gas
    type(dm_t) :: all_dm
    type(h5_writer_t) :: w
    character(len=:), allocatable :: path, prev, new
    character(len=4) :: rr
    character(len=msg_len) :: text
    integer(hid_t) :: file, g
    integer :: e, r, status, k
    logical :: exists
    ierr = 0
    path = checkpoint_path(dir, s%cfg%snapshot_prefix, .false.)
    prev = checkpoint_path(dir, s%cfg%snapshot_prefix, .true.)
    new = path//'.new'
    w%comm = s%dom%comm
    w%rank = s%dom%rank
    w%nranks = s%dom%nranks
    allocate(w%ranks(0:w%nranks - 1))
    w%ranks = -1
    n_written = n_written + 1
    ! the snapshot part: every particle gathered in the loaded order (asph_snapshot)
    call gather_gas(s%dom, s%cfg%ndim, s%gas, all_gas)
    call gather_dm(s%dom, s%cfg%ndim, s%dm, all_dm)
    if (w%rank == 0) then
      call write_snapshot(new, s, all_gas, all_dm, scene_text, version, git_revision, ierr)
      if (ierr == 0) then
        call h5fopen_f(new, H5F_ACC_RDWR_F, file, e)
        if (e /= 0) w%err = e
        call h5_group(file, 'Checkpoint', g, w%err)
        call attr_int32(g, 'FormatVersion', checkpoint_format_version, w%err)
        call attr_string(g, 'CodeVersion', version, w%err)
        call attr_string(g, 'GitRevision', git_revision, w%err)
        call attr_int32(g, 'NRanks', w%nranks, w%err)
        call attr_int32(g, 'NextOutput', next_output, w%err)
        call attr_int64(g, 'Step', s%step, w%err)
        call attr_real(g, 'Time', s%t, w%err)
        call attr_string(g, 'DtCriterion', trim(s%dt_criterion)//' ', w%err)
        call checksum_add_ints(w%sum, [int(checkpoint_format_version, i8), int(w%nranks, i8), &
                                       int(next_output, i8)])
        call checksum_add_text(w%sum, scene_text)
        call put_ints(g, 'SceneText', [(int(ichar(scene_text(k:k)), i8), k = 1, len(scene_text))], w%err)
        do r = 0, w%nranks - 1
          write(rr, '(i4.4)') r
          call h5_group(g, 'Rank_'//rr, w%ranks(r), w%err)
          call subgroups(w%ranks(r), w%err)
        end do
      end if
    end if
    call MPI_Bcast(ierr, 1, MPI_INTEGER, 0, w%comm, e)
    if (ierr /= 0) return               ! rank 0 raised it (the snapshot could not be written)
    call run_state_fields(s, w)
    if (w%rank == 0) then
      call attr_int64s(g, 'Checksum', w%sum, w%err)
      do r = 0, w%nranks - 1
        call h5_close_group(w%ranks(r), w%err)
      end do
      call h5_close_group(g, w%err)
      call h5fclose_f(file, e)
      if (w%err == 0 .and. e /= 0) w%err = e
      if (w%err /= 0) then
        write(text, '(a)') 'cannot write checkpoint '''//new//''': HDF5 error at '//trim(h5_failed)
        call raise_error(ERR_IO, trim(text), ierr)
      end if
      ! durable before it replaces anything; then the generations move, the directory last
      if (ierr == 0 .and. c_fsync_path(new//c_null_char) /= 0) &
        call raise_error(ERR_IO, 'cannot fsync checkpoint '''//new//'''', ierr)
      if (ierr == 0) then
        inquire(file=path, exist=exists)
        if (exists) then
          call rename(path, prev, status)
          if (status /= 0) call raise_error(ERR_IO, 'cannot rename '''//path//''' to '''//prev//'''', ierr)
        end if
      end if
      if (ierr == 0) then
        call rename(new, path, status)
        if (status /= 0) call raise_error(ERR_IO, 'cannot rename '''//new//''' to '''//path//'''', ierr)
      end if
      if (ierr == 0) status = c_fsync_path(trim(dir)//c_null_char)
    end if
    call MPI_Bcast(ierr, 1, MPI_INTEGER, 0, w%comm, e)
  end subroutine write_checkpoint

  subroutine subgroups(loc, err)
    integer(hid_t), intent(in) :: loc
    integer, intent(inout) :: err
    integer(hid_t) :: g
    integer :: k
    character(len=5), parameter :: names(5) = [character(len=5) :: 'state', 'gas', 'dm', 'pairs', 'halo']
    do k = 1, size(names)
      call h5_group(loc, trim(names(k)), g, err)
      call h5_close_group(g, err)
    end do
  end subroutine subgroups

  subroutine put_ints(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(i8), intent(in) :: values(:)
    integer, intent(inout) :: err
    integer(i8), allocatable, target :: buf(:)
    integer(hid_t) :: space, dset
    integer :: e, e2
    if (err /= 0) return
    allocate(buf(max(1, size(values))))   ! signed int64 (dt_particle = -1 among the scalars)
    buf(1:size(values)) = values
    call h5screate_simple_f(1, [int(size(values), hsize_t)], space, e)
    if (e == 0) then
      call h5dcreate_f(loc, name, H5T_STD_I64LE, space, dset, e)
      if (e == 0) then
        call h5dwrite_f(dset, h5kind_to_type(i8, H5_INTEGER_KIND), c_loc(buf), e)
        call h5dclose_f(dset, e2)
      end if
      call h5sclose_f(space, e2)
    end if
    if (e /= 0) then
      err = e
      h5_failed = 'dataset '//name
    end if
  end subroutine put_ints

  !> Gather one field's buffers to rank 0, which writes one dataset per rank that has the
  !> field and adds every rank's count and values to the checksum.
  subroutine write_reals(io, name, kind, ncomp, buf, found)
    class(h5_writer_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    real(dp), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    integer, allocatable :: counts(:), displs(:)
    real(dp), allocatable :: all(:), mine(:)
    integer(hid_t) :: dset
    integer :: n, r, e
    if (found) then
      mine = buf
    else
      allocate(mine(0))
    end if
    n = merge(size(mine), -1, found)
    call gather_counts(io%comm, io%rank, io%nranks, n, counts, displs)
    allocate(all(max(1, sum(max(counts, 0)))))
    call MPI_Gatherv(mine, size(mine), MPI_DOUBLE_PRECISION, all, max(counts, 0), displs, &
                     MPI_DOUBLE_PRECISION, 0, io%comm, e)
    if (io%rank /= 0) return
    do r = 0, io%nranks - 1
      call checksum_add_text(io%sum, name)
      call checksum_add_ints(io%sum, [int(counts(r), i8)])
      if (counts(r) < 0) cycle
      call checksum_add_reals(io%sum, all(displs(r) + 1:displs(r) + counts(r)))
      call dset_reals(io%ranks(r), name, all(displs(r) + 1:displs(r) + counts(r)), dset, io%err)
      call dset_close(dset, io%err)
    end do
    call kill_hook(name)
  end subroutine write_reals

  subroutine write_ints(io, name, kind, ncomp, buf, found)
    class(h5_writer_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    integer(i8), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    integer, allocatable :: counts(:), displs(:)
    integer(i8), allocatable :: all(:), mine(:)
    integer :: n, r, e
    if (found) then
      mine = buf
    else
      allocate(mine(0))
    end if
    n = merge(size(mine), -1, found)
    call gather_counts(io%comm, io%rank, io%nranks, n, counts, displs)
    allocate(all(max(1, sum(max(counts, 0)))))
    call MPI_Gatherv(mine, size(mine), MPI_INTEGER8, all, max(counts, 0), displs, MPI_INTEGER8, 0, io%comm, e)
    if (io%rank /= 0) return
    do r = 0, io%nranks - 1
      call checksum_add_text(io%sum, name)
      call checksum_add_ints(io%sum, [int(counts(r), i8)])
      if (counts(r) < 0) cycle
      call checksum_add_ints(io%sum, all(displs(r) + 1:displs(r) + counts(r)))
      call put_ints(io%ranks(r), name, all(displs(r) + 1:displs(r) + counts(r)), io%err)
    end do
  end subroutine write_ints

  subroutine gather_counts(comm, rank, nranks, n, counts, displs)
    type(MPI_Comm), intent(in) :: comm
    integer, intent(in) :: rank, nranks, n
    integer, allocatable, intent(out) :: counts(:), displs(:)
    integer :: r, e
    allocate(counts(0:nranks - 1), displs(0:nranks - 1))
    call MPI_Gather(n, 1, MPI_INTEGER, counts, 1, MPI_INTEGER, 0, comm, e)
    if (rank /= 0) counts = 0
    displs(0) = 0
    do r = 1, nranks - 1
      displs(r) = displs(r - 1) + max(counts(r - 1), 0)
    end do
  end subroutine gather_counts

  !> The test hook (tests/test_restart.py): ASPH_TEST_KILL_IN_CHECKPOINT = K kills this
  !> process with SIGKILL in the middle of writing its K-th checkpoint (after the gas
  !> positions), to prove that a crash during a write leaves a good checkpoint.
  subroutine kill_hook(name)
    character(len=*), intent(in) :: name
    character(len=32) :: value
    integer :: length, status, k, ios
    if (name /= 'gas/x' .and. name /= 'dm/x') return
    call get_environment_variable('ASPH_TEST_KILL_IN_CHECKPOINT', value, length, status)
    if (status /= 0 .or. length == 0) return
    read(value, *, iostat=ios) k
    if (ios == 0 .and. k == n_written) call kill(getpid(), 9)
  end subroutine kill_hook

  ! ================================================================ reading
  !> Read the newest good checkpoint of DIR into s (collective).  s%cfg holds the scene
  !> and s%dom the communicator.  scene_text: the checkpoint's resolved scene (rank 0);
  !> next_output: its next output index; path: the file used.  fallback: a corrupt newest
  !> checkpoint is skipped for the previous generation (else it is an error).
  subroutine read_checkpoint(dir, s, fallback, scene_text, next_output, path, ierr)
    character(len=*), intent(in) :: dir
    type(state_t), intent(inout) :: s
    logical, intent(in) :: fallback
    character(len=:), allocatable, intent(out) :: scene_text
    integer, intent(out) :: next_output
    character(len=path_len), intent(out) :: path
    integer, intent(out) :: ierr
    type(h5_reader_t) :: rd
    character(len=msg_len) :: why, first_why
    character(len=path_len) :: candidates(2)
    integer(hid_t) :: file, g
    integer(i8) :: one(1), iv(3)
    integer(i8), allocatable :: text_codes(:)
    integer :: e, k, r, err, info(2)
    character(len=4) :: rr
    logical :: exists, good
    ierr = 0
    path = ''
    next_output = 1
    scene_text = ''
    err = 0
    call h5_init(err)
    if (s%dom%rank == 0) then
      candidates(1) = checkpoint_path(dir, s%cfg%snapshot_prefix, .false.)
      candidates(2) = checkpoint_path(dir, s%cfg%snapshot_prefix, .true.)
      first_why = ''
      do k = 1, 2
        inquire(file=trim(candidates(k)), exist=exists)
        if (.not. exists) cycle
        call verify(trim(candidates(k)), good, why)
        if (good) then
          path = candidates(k)
          if (len_trim(first_why) > 0) write(error_unit, '(a)') 'asphpm: warning: '//trim(first_why)// &
            '; restarting from the previous checkpoint '''//trim(path)//''''
          exit
        end if
        if (len_trim(first_why) == 0) first_why = why
        if (.not. fallback) exit
      end do
      if (len_trim(path) == 0) then
        if (len_trim(first_why) > 0) then
          if (fallback) then
            call raise_error(ERR_IO, trim(first_why)//', and no previous checkpoint is good', ierr)
          else
            call raise_error(ERR_IO, trim(first_why)//' (--restart-fallback uses the previous checkpoint, '// &
                             trim(candidates(2))//', if it is good)', ierr)
          end if
        else
          call raise_error(ERR_INPUT, 'no checkpoint in '''//trim(dir)//''' (looked for '''// &
                           trim(candidates(1))//''')', ierr)
        end if
      end if
    end if
    call MPI_Bcast(ierr, 1, MPI_INTEGER, 0, s%dom%comm, e)
    if (ierr /= 0) return
    call MPI_Bcast(path, path_len, MPI_CHARACTER, 0, s%dom%comm, e)

    ! every rank reads (read-only) its part
    call h5fopen_f(trim(path), H5F_ACC_RDONLY_F, file, e)
    if (e /= 0) err = e
    call h5_open_group(file, 'Checkpoint', g, err)
    call read_attr_int64s(g, 'NRanks', one, err)
    rd%nold = int(one(1))
    call read_attr_int64s(g, 'NextOutput', one, err)
    next_output = int(one(1))
    rd%writing = .false.
    rd%me = s%dom%rank
    rd%same = rd%nold == s%dom%nranks
    allocate(rd%n_gas(0:rd%nold - 1), rd%n_dm(0:rd%nold - 1), rd%ranks(0:rd%nold - 1))
    rd%ranks = -1
    do r = 0, rd%nold - 1
      write(rr, '(i4.4)') r
      call h5_open_group(g, 'Rank_'//rr, rd%ranks(r), err)
      call read_i8(rd%ranks(r), 'state/ints', iv, err)
      rd%n_gas(r) = iv(1)
      rd%n_dm(r) = iv(3)
    end do
    if (s%dom%rank == 0) then
      call read_all_i8(g, 'SceneText', text_codes, err)
      if (err == 0) then
        deallocate(scene_text)
        allocate(character(len=size(text_codes)) :: scene_text)
        do k = 1, size(text_codes)
          scene_text(k:k) = achar(text_codes(k))
        end do
      end if
    end if
    rd%err = err
    if (err == 0) call run_state_fields(s, rd)
    err = rd%err
    do r = 0, rd%nold - 1
      call h5_close_group(rd%ranks(r), err)
    end do
    call h5_close_group(g, err)
    call h5fclose_f(file, e)
    info = [err, 0]
    call MPI_Allreduce(MPI_IN_PLACE, info, 2, MPI_INTEGER, MPI_MAX, s%dom%comm, e)
    if (info(1) /= 0) then
      call raise_error(ERR_IO, 'cannot read checkpoint '''//trim(path)//''': HDF5 error at '//trim(h5_failed), ierr)
      return
    end if
    if (.not. rd%same) call prepare_reshare(s)   ! all particles on every rank: shared out again
    call resume_run(s, rd%same, ierr)
  end subroutine read_checkpoint

  !> Is the checkpoint at path complete and intact: its format version ours and its
  !> checksum that of its content?  (rank 0 only)
  subroutine verify(path, good, why)
    character(len=*), intent(in) :: path
    logical, intent(out) :: good
    character(len=*), intent(out) :: why
    type(h5_reader_t) :: v
    type(state_t) :: scratch
    integer(hid_t) :: file, g
    integer(i8) :: one(1), stored(2)
    integer(i8), allocatable :: text_codes(:)
    integer :: e, r, err, k
    character(len=4) :: rr
    character(len=:), allocatable :: text
    good = .false.
    err = 0
    call h5eset_auto_f(0, e)
    call h5fopen_f(path, H5F_ACC_RDONLY_F, file, e)
    if (e /= 0) then
      why = 'checkpoint '''//path//''' is not a readable HDF5 file (truncated or corrupt)'
      return
    end if
    call h5_open_group(file, 'Checkpoint', g, err)
    call read_attr_int64s(g, 'FormatVersion', one, err)
    if (err == 0 .and. one(1) /= checkpoint_format_version) then
      write(why, '(a,i0,a,i0,a)') 'checkpoint '''//path//''' has format version ', one(1), &
        '; this code reads version ', checkpoint_format_version, ' only'
      call h5_close_group(g, err)
      call h5fclose_f(file, e)
      return
    end if
    call read_attr_int64s(g, 'NRanks', one, err)
    v%nold = int(max(1_i8, one(1)))
    allocate(v%ranks(0:v%nold - 1))
    v%ranks = -1
    call read_attr_int64s(g, 'NextOutput', one, err)
    call checksum_add_ints(v%sum, [int(checkpoint_format_version, i8), int(v%nold, i8), one(1)])
    call read_all_i8(g, 'SceneText', text_codes, err)
    if (err == 0) then
      allocate(character(len=size(text_codes)) :: text)
      do k = 1, size(text_codes)
        text(k:k) = achar(text_codes(k))
      end do
      call checksum_add_text(v%sum, text)
    end if
    call read_attr_int64s(g, 'Checksum', stored, err)
    do r = 0, v%nold - 1
      write(rr, '(i4.4)') r
      call h5_open_group(g, 'Rank_'//rr, v%ranks(r), err)
    end do
    v%writing = .false.
    v%verify = .true.
    v%err = err
    scratch%cfg%ndim = 1
    if (err == 0) call run_state_fields(scratch, v)
    err = v%err
    do r = 0, v%nold - 1
      call h5_close_group(v%ranks(r), err)
    end do
    call h5_close_group(g, err)
    call h5fclose_f(file, e)
    if (err /= 0) then
      why = 'checkpoint '''//path//''' is incomplete or corrupt (HDF5 error at '//trim(h5_failed)//')'
      return
    end if
    if (any(v%sum /= stored)) then
      why = 'checkpoint '''//path//''' is corrupt: its checksum does not match its content'
      return
    end if
    good = .true.
    why = ''
  end subroutine verify

  subroutine read_i8(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(i8), intent(out) :: values(:)
    integer, intent(inout) :: err
    integer(i8), allocatable :: all(:)
    values = 0
    call read_all_i8(loc, name, all, err)
    if (err == 0 .and. size(all) >= size(values)) values = all(1:size(values))
  end subroutine read_i8

  subroutine read_all_i8(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    integer(i8), allocatable, intent(out) :: values(:)
    integer, intent(inout) :: err
    integer :: rank
    integer(hsize_t) :: dims(3)
    call read_dset_shape(loc, name, rank, dims, err)
    allocate(values(max(0_hsize_t, dims(1))))
    if (err == 0 .and. size(values) > 0) call read_dset_int64s(loc, name, values, err)
  end subroutine read_all_i8

  subroutine read_all_reals(loc, name, values, err)
    integer(hid_t), intent(in) :: loc
    character(len=*), intent(in) :: name
    real(dp), allocatable, intent(out) :: values(:)
    integer, intent(inout) :: err
    integer :: rank
    integer(hsize_t) :: dims(3)
    call read_dset_shape(loc, name, rank, dims, err)
    allocate(values(max(0_hsize_t, dims(1))))
    if (err == 0 .and. size(values) > 0) call read_dset_reals(loc, name, values, err)
  end subroutine read_all_reals

  !> The ranks whose datasets a field is read from, and how many items of each: this
  !> rank's whole array (same layout); else for particles every old rank's own ones.
  subroutine sources(io, kind, r_lo, r_hi, keep)
    class(h5_reader_t), intent(in) :: io
    integer, intent(in) :: kind
    integer, intent(out) :: r_lo, r_hi
    integer(i8), allocatable, intent(out) :: keep(:)
    allocate(keep(0:io%nold - 1))
    keep = -1                       ! all of it
    if (io%verify) then
      r_lo = 0
      r_hi = io%nold - 1
    else if (io%same) then
      r_lo = io%me
      r_hi = io%me
    else if (kind == CK_GAS) then
      r_lo = 0
      r_hi = io%nold - 1
      keep = io%n_gas
    else if (kind == CK_DM) then
      r_lo = 0
      r_hi = io%nold - 1
      keep = io%n_dm
    else                            ! scalars from rank 0; the pairs and halo are rebuilt
      r_lo = 0
      r_hi = -1
    end if
  end subroutine sources

  subroutine read_reals(io, name, kind, ncomp, buf, found)
    class(h5_reader_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    real(dp), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    real(dp), allocatable :: part(:)
    integer(i8), allocatable :: keep(:)
    integer :: r, r_lo, r_hi
    call sources(io, kind, r_lo, r_hi, keep)
    if (.not. io%same .and. .not. io%verify .and. name == 'state/reals') then
      r_lo = 0
      r_hi = 0
    end if
    found = .false.
    if (allocated(buf)) deallocate(buf)
    allocate(buf(0))
    do r = r_lo, r_hi
      if (io%verify) call checksum_add_text(io%sum, name)
      if (.not. h5_exists(io%ranks(r), name, io%err)) then
        if (io%verify) call checksum_add_ints(io%sum, [-1_i8])
        cycle
      end if
      call read_all_reals(io%ranks(r), name, part, io%err)
      if (io%verify) then
        call checksum_add_ints(io%sum, [int(size(part), i8)])
        call checksum_add_reals(io%sum, part)
        cycle
      end if
      if (keep(r) >= 0) part = part(1:keep(r)*ncomp)
      buf = [buf, part]
      found = .true.
    end do
  end subroutine read_reals

  subroutine read_ints(io, name, kind, ncomp, buf, found)
    class(h5_reader_t), intent(inout) :: io
    character(len=*), intent(in) :: name
    integer, intent(in) :: kind
    integer, intent(inout) :: ncomp
    integer(i8), allocatable, intent(inout) :: buf(:)
    logical, intent(inout) :: found
    integer(i8), allocatable :: part(:), keep(:)
    integer :: r, r_lo, r_hi
    call sources(io, kind, r_lo, r_hi, keep)
    if (.not. io%same .and. .not. io%verify .and. name == 'state/ints') then
      r_lo = 0
      r_hi = 0
    end if
    found = .false.
    if (allocated(buf)) deallocate(buf)
    allocate(buf(0))
    do r = r_lo, r_hi
      if (io%verify) call checksum_add_text(io%sum, name)
      if (.not. h5_exists(io%ranks(r), name, io%err)) then
        if (io%verify) call checksum_add_ints(io%sum, [-1_i8])
        cycle
      end if
      call read_all_i8(io%ranks(r), name, part, io%err)
      if (io%verify) then
        call checksum_add_ints(io%sum, [int(size(part), i8)])
        call checksum_add_ints(io%sum, part)
        cycle
      end if
      if (keep(r) >= 0) part = part(1:keep(r)*ncomp)
      buf = [buf, part]
      found = .true.
    end do
  end subroutine read_ints

  ! ================================================================ scenes
  !> The keys (group.key) whose values differ between two resolved scenes, outside the
  !> keys safe to change (safe_keys); n_changed of them in `changed`, comma-separated.
  subroutine scene_changes(old_text, new_text, changed, n_changed, ierr)
    character(len=*), intent(in) :: old_text, new_text
    character(len=:), allocatable, intent(out) :: changed
    integer, intent(out) :: n_changed, ierr
    type(nml_entry_t), allocatable :: a(:), b(:)
    integer :: na, nb, i, j
    logical :: same, seen
    changed = ''
    n_changed = 0
    call flatten_namelist(old_text, a, na, ierr)
    if (ierr == 0) call flatten_namelist(new_text, b, nb, ierr)
    if (ierr /= 0) return
    do i = 1, na                          ! changed or removed keys
      if (any(safe_keys == a(i)%key)) cycle
      seen = .false.
      same = .false.
      do j = 1, nb
        if (b(j)%key /= a(i)%key) cycle
        seen = .true.
        same = same_values(a(i), b(j))
        exit
      end do
      if (.not. same) call add(a(i)%key)
    end do
    do j = 1, nb                          ! added keys
      if (any(safe_keys == b(j)%key)) cycle
      seen = .false.
      do i = 1, na
        if (a(i)%key == b(j)%key) seen = .true.
      end do
      if (.not. seen) call add(b(j)%key)
    end do
  contains
    subroutine add(key)
      character(len=*), intent(in) :: key
      n_changed = n_changed + 1
      if (n_changed == 1) then
        changed = key
      else
        changed = changed//', '//key
      end if
    end subroutine add
  end subroutine scene_changes

  logical function same_values(a, b)
    type(nml_entry_t), intent(in) :: a, b
    integer :: k
    same_values = a%n == b%n .and. a%kind == b%kind
    if (.not. same_values) return
    do k = 1, a%n
      if (a%values(k)%text /= b%values(k)%text) same_values = .false.
    end do
  end function same_values
end module asph_checkpoint_io
