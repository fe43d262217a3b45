/* Memory of the MPS2 FPGA images that QEMU emulates (mps2-an386: Cortex-M4, mps2-an500:
   Cortex-M7): ZBT SSRAM1 (4 MiB at 0x00000000) for code and constants, ZBT SSRAM2/3
   (4 MiB at 0x20000000) for data, bss, heap-free stack. Written for metacal's target bench. */
ENTRY(Reset_Handler)
MEMORY
{
  CODE (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
  RAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
_stack_top = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS
{
  .text :
  {
    KEEP(*(.vectors))
    *(.text*)
    *(.rodata*)
    . = ALIGN(4);
  } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  _data_load = LOADADDR(.data);
  .data :
  {
    _data_start = .;
    *(.data*)
    . = ALIGN(4);
    _data_end = .;
  } > RAM AT > CODE
  .bss (NOLOAD) :
  {
    _bss_start = .;
    *(.bss*)
    *(COMMON)
    . = ALIGN(4);
    _bss_end = .;
  } > RAM
  end = .;        /* for newlib's _sbrk stub (never called: the library uses no heap) */
}
