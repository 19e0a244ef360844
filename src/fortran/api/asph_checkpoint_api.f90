!> The f2py layer of checkpoints (docs/restart.md): the Python driver writes and reads the
!> same file as asphpm (asph_checkpoint_io) with h5py, through these calls over
!> asph_checkpoint's run_state_fields and its checksum.  Plain arrays only.
module asph_checkpoint_api
  use, intrinsic :: iso_c_binding, only: c_double, c_int, c_int64_t
  implicit none
  private
  public :: api_ckpt_collect, api_ckpt_info, api_ckpt_reals, api_ckpt_ints, api_ckpt_begin_restore, &
            api_ckpt_put_reals, api_ckpt_put_ints, api_ckpt_restore, api_checksum, api_ckpt_format

contains

  !> The checkpoint format version this engine writes and reads.
  subroutine api_ckpt_format(version)
    use asph_checkpoint, only: checkpoint_format_version
    integer(c_int), intent(out) :: version
    version = checkpoint_format_version
  end subroutine api_ckpt_format

  !> Collect this rank's run state (run_state_fields); nfields entries, read with
  !> api_ckpt_info and api_ckpt_reals / api_ckpt_ints.
  subroutine api_ckpt_collect(nfields)
    use asph_session, only: sim
    use asph_checkpoint_store, only: store
    use asph_checkpoint, only: run_state_fields
    integer(c_int), intent(out) :: nfields
    store%n = 0
    store%writing = .true.
    call run_state_fields(sim, store)
    nfields = store%n
  end subroutine api_ckpt_collect

  !> Entry k of the collected state: name, kind (1 gas, 2 dm, 3 other), components per
  !> item, integer (1) or real (0), present (1/0), number of values.
  subroutine api_ckpt_info(k, name, kind, ncomp, is_int, found, n)
    use asph_checkpoint_store, only: store
    integer(c_int), intent(in) :: k
    character(len=32), intent(out) :: name
    integer(c_int), intent(out) :: kind, ncomp, is_int, found, n
    name = store%e(k)%name
    kind = store%e(k)%kind
    ncomp = store%e(k)%ncomp
    is_int = merge(1, 0, store%e(k)%is_int)
    found = merge(1, 0, store%e(k)%found)
    if (store%e(k)%is_int) then
      n = size(store%e(k)%iv)
    else
      n = size(store%e(k)%r)
    end if
  end subroutine api_ckpt_info

  subroutine api_ckpt_reals(k, n, values)
    use asph_checkpoint_store, only: store
    integer(c_int), intent(in) :: k, n
    real(c_double), intent(out) :: values(n)
    values = store%e(k)%r(1:n)
  end subroutine api_ckpt_reals

  subroutine api_ckpt_ints(k, n, values)
    use asph_checkpoint_store, only: store
    integer(c_int), intent(in) :: k, n
    integer(c_int64_t), intent(out) :: values(n)
    values = store%e(k)%iv(1:n)
  end subroutine api_ckpt_ints

  !> Start handing a checkpoint's fields to the engine (api_ckpt_put_*, then restore).
  subroutine api_ckpt_begin_restore()
    use asph_checkpoint_store, only: store
    store%n = 0
    store%writing = .false.
  end subroutine api_ckpt_begin_restore

  subroutine api_ckpt_put_reals(name, n, values)
    use asph_checkpoint_store, only: store
    use asph_checkpoint, only: field_entry_t
    character(len=*), intent(in) :: name
    integer(c_int), intent(in) :: n
    real(c_double), intent(in) :: values(n)
    type(field_entry_t) :: entry
    entry%name = name
    entry%found = .true.
    entry%r = values
    call store%add(entry)
  end subroutine api_ckpt_put_reals

  subroutine api_ckpt_put_ints(name, n, values)
    use asph_checkpoint_store, only: store
    use asph_checkpoint, only: field_entry_t
    character(len=*), intent(in) :: name
    integer(c_int), intent(in) :: n
    integer(c_int64_t), intent(in) :: values(n)
    type(field_entry_t) :: entry
    entry%name = name
    entry%found = .true.
    entry%is_int = .true.
    entry%iv = values
    call store%add(entry)
  end subroutine api_ckpt_put_ints

  !> Take the fields handed over into the state and resume (asph_integrator's resume_run);
  !> same_layout = 1: this rank's own fields of a checkpoint of this rank count (bit for
  !> bit), 0: every rank's own particles of another rank count.  Collective.
  subroutine api_ckpt_restore(same_layout, ierr)
    use asph_session, only: sim
    use asph_checkpoint_store, only: store
    use asph_checkpoint, only: run_state_fields, prepare_reshare
    use asph_integrator, only: resume_run
    use asph_errors, only: clear_error
    integer(c_int), intent(in) :: same_layout
    integer(c_int), intent(out) :: ierr
    integer :: e
    call clear_error()
    store%writing = .false.
    call run_state_fields(sim, store)
    if (same_layout == 0) call prepare_reshare(sim)
    call resume_run(sim, same_layout /= 0, e)
    ierr = e
    store%n = 0
  end subroutine api_ckpt_restore

  !> Add n 64-bit words to the Fletcher-64 checksum c (asph_checkpoint; reals are passed
  !> as their bit patterns, text as character codes).
  subroutine api_checksum(c, n, words)
    use asph_checkpoint, only: checksum_add_ints
    use asph_kinds, only: i8
    integer(c_int64_t), intent(inout) :: c(2)
    integer(c_int), intent(in) :: n
    integer(c_int64_t), intent(in) :: words(n)
    integer(i8) :: sums(2)
    sums = c
    call checksum_add_ints(sums, words)
    c = sums
  end subroutine api_checksum
end module asph_checkpoint_api
