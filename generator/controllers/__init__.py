"""The controller classes, one module each, behind one interface (`base.ControllerClass`);
`generator.designs.CONTROLLER_CLASSES` is their registry."""
