/* The interrupt handlers are in src/irq.rs's __INTERRUPTS table; nothing to PROVIDE. */
